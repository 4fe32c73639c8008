"""Every task plans with a model learned from its own prior's data: the fault found in ``hopper_mlp`` (docs/do_no_harm.md).

A model is accurate where its data was. A task whose prior was replaced keeps planning with the old prior's model
unless someone rebuilds it; ``hopper_mlp`` (``hopper_sac``'s data) ranks the ``hopper_sac_v2`` prior's samples at
0.371 against 0.640 on its own prior's states. This test reads which prior's data each task's shipped model was
learned from (its manifest) and holds it to the task's prior, with the exceptions stated below.
"""

import json
import re

import pytest

from residual_mppi_gym import assets
from residual_mppi_gym.tasks import TASKS

#: Tasks planning with a model of another prior's data, and why. An entry that no longer holds fails the test.
OTHER_PRIORS_DATA = {
    "hopper": ("hopper_sac", "Table 1's Hopper figures were measured with it; --model hopper_mlp_v2 plans with v2's data"),
    "halfcheetah-bc": ("halfcheetah_sac", "the prior is cloned from halfcheetah_sac: the expert's states, as in the paper"),
}


def model_of(task, monkeypatch):
    """The shipped model's name the task's factory loads (``None``: not a shipped file, e.g. analytic dynamics)."""
    names = []
    monkeypatch.setattr(assets, "load_dynamics", lambda name, *a, **k: names.append(name))
    task.dynamics_factory()
    return names[0] if names else None


def data_prior(name):
    """The prior whose data the shipped model ``name`` was learned from, as its manifest says."""
    manifest = json.loads((assets.ASSETS / "dynamics" / name / "manifest.json").read_text())
    prior = manifest.get("prior")
    if isinstance(prior, dict):
        return prior["name"]
    if isinstance(prior, str):
        return prior
    found = re.search(r"of the shipped (\w+) prior", manifest["data"])
    assert found, f"{name}'s manifest names no prior: {manifest['data']!r}"
    return found.group(1)


@pytest.mark.parametrize("name", sorted(TASKS))
def test_a_tasks_model_was_learned_from_its_own_priors_data(name, monkeypatch):
    task = TASKS[name]
    model = model_of(task, monkeypatch)
    if model is None:
        assert name not in OTHER_PRIORS_DATA
        return
    learned_from = data_prior(model)
    if name in OTHER_PRIORS_DATA:
        assert learned_from == OTHER_PRIORS_DATA[name][0] != task.prior, "the exception no longer holds: remove it"
    else:
        assert learned_from == task.prior, f"{name}'s model {model} was learned from {learned_from}'s data, not {task.prior}'s"


def test_the_manifests_of_hoppers_models_name_their_data():
    """The known answers: the task's model is the first prior's, the v2 model and the ensemble the current one's."""
    assert data_prior("hopper_mlp") == "hopper_sac"
    assert data_prior("hopper_mlp_v2") == data_prior("hopper_ens5") == TASKS["hopper"].prior == "hopper_sac_v2"
