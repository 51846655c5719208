"""`python -m sb3_ald.enjoy --algo ald --env IMaze-9-v0 -f logs/ --no-render`: rl-zoo3's enjoy."""

from sb3_ald.zoo import run  # first: it names the extra when rl-zoo3 is missing

if __name__ == "__main__":
    from rl_zoo3.enjoy import enjoy

    run(enjoy)
