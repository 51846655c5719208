"""`python -m sb3_ald.record_video --algo ald --env IMaze-9-v0 -f logs/ -n 300`: rl-zoo3's recorder.

rl-zoo3's recorder is a script (its code sits under ``__main__``), so it is run as one.
"""

import runpy

from sb3_ald.zoo import run

if __name__ == "__main__":
    run(lambda: runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False))
