"""`python -m sb3_ald.train --algo ald --env IMaze-9-v0 -conf experiments/ald_cpu.yml`: rl-zoo3's trainer."""

from rl_zoo3.train import train

from sb3_ald.zoo import run

if __name__ == "__main__":
    run(train, default_config=True)
