"""`python -m sb3_ald.train --algo ald --env IMaze-9-v0 -conf experiments/ald_cpu.yml`: rl-zoo3's trainer."""

from sb3_ald.zoo import run  # first: it names the extra when rl-zoo3 is missing

if __name__ == "__main__":
    from rl_zoo3.train import train

    run(train, default_config=True)
