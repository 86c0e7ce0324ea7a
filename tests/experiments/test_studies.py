"""Every shipped study file plans cleanly (paper scale and a single-machine scale); nothing runs."""

from pathlib import Path

import pytest

from reciperl.experiments import sweep

STUDIES = sorted((Path(__file__).resolve().parents[2] / "studies").glob("*.yaml"))


def test_the_paper_studies_are_shipped():
    names = {p.stem for p in STUDIES}
    for n in ("sipga-exp-a", "sipga-exp-b-first-order", "sipga-exp-b-natural", "sipga-exp-c-optimizer",
              "sipga-exp-c-init", "sipga-exp-c-sharing", "sipga-exp-c-adam-eps", "sipga-exp-d", "sipga-exp-d-ppo",
              "sipga-exp-d-trpo"):
        assert n in names


@pytest.mark.parametrize("path", STUDIES, ids=lambda p: p.stem)
def test_study_plans(path):
    pytest.importorskip("mujoco")
    spec, runs = sweep.plan(path)
    assert runs and len({r.run_id for r in runs}) == len(runs)
    _, small = sweep.plan(path, 0.01)
    assert 0 < len(small) <= len(runs) and all(r.steps <= spec.steps for r in small)
    if path.stem == "sipga-exp-a":
        assert len(runs) == 7 * 256  # 16 cells x 16 draws per environment, as in the paper
