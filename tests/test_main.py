"""`python -m sb3_ald`, the README's main job: train, evaluate and save the actor."""

import multiprocessing

from sb3_ald.__main__ import main
from sb3_ald.ald import ALD


def test_main_job_on_actor_processes_saves_a_loadable_actor(tmp_path, capsys):
    save = tmp_path / "ald_model"
    main(["--steps", "300", "--actors", "processes", "--n-envs", "2", "--save", str(save)])
    assert "actor return" in capsys.readouterr().out
    model = ALD.load(save)
    assert model.actors == "processes" and model.n_actors == 2
    assert multiprocessing.active_children() == []
