"""`python -m sb3_ald.enjoy --algo ald --env IMaze-9-v0 -f logs/ --no-render`: rl-zoo3's enjoy."""

from rl_zoo3.enjoy import enjoy

from sb3_ald.zoo import run

if __name__ == "__main__":
    run(enjoy)
