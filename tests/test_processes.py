"""Scripts without the ``__name__`` guard get one short error, not a traceback from every subprocess."""

import subprocess
import sys

import pytest

from sb3_ald.processes import UNGUARDED_MESSAGE


@pytest.mark.parametrize(
    "model",
    [
        pytest.param('VMPO("LstmPolicy", "CartPole-v1", n_envs=2)', marks=pytest.mark.slow),
        'VMPO("LstmPolicy", "CartPole-v1", n_envs=2, actors="processes")',
        'ALD("LstmPolicy", "CartPole-v1", batch_size=1, n_steps=8, distill_in="process", async_learner=0)',
    ],
    ids=["SubprocVecEnv", "actor processes", "a distill process"],
)
def test_a_script_without_the_main_guard_gets_one_error_that_says_what_to_do(tmp_path, model):
    script = tmp_path / "train.py"
    script.write_text(f"from sb3_ald import ALD, VMPO\n{model}.learn(64)\n")
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 1
    assert UNGUARDED_MESSAGE in done.stderr
    assert "bootstrapping phase" not in done.stderr, "a child printed Python's own refusal"
    assert done.stderr.count("Traceback") == 1, done.stderr


def test_the_same_script_with_the_guard_trains(tmp_path):
    script = tmp_path / "train.py"
    script.write_text(
        "from sb3_ald import VMPO\n"
        'if __name__ == "__main__":\n'
        '    model = VMPO("LstmPolicy", "CartPole-v1", n_envs=2, batch_size=2)\n'
        "    model.learn(200)\n"
        "    model.close()\n"
        '    print("trained", model.num_timesteps)\n'
    )
    done = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "trained" in done.stdout
