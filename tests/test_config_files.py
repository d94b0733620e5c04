"""config/*.yaml is the graph's one spec (`goid params`), and every key in it is a parameter a node declares."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import yaml

from goid_curriculum.bag.recorder_node import RecorderParams
from goid_curriculum.cli.main import main as goid_main
from goid_curriculum.cli.train_commands import params_yaml
from goid_curriculum.curriculum_node import CurriculumParameters
from goid_curriculum.runs.train import ENVS
from learner_node.node import LearnerParameters
from sim_node.node import SimParameters

CONFIG = Path(__file__).resolve().parents[1] / "config"
DECLARED = {"/curriculum": CurriculumParameters, "/learner": LearnerParameters, "/recorder": RecorderParams,
            "/sim/sim_node": SimParameters}


@pytest.mark.parametrize("env", ENVS)
def test_config_file_is_what_goid_params_makes(env):
    assert (CONFIG / f"{env}.yaml").read_text() == params_yaml(env), f"regenerate: goid params --env {env}"


@pytest.mark.parametrize("env", ENVS)
def test_every_key_is_a_declared_parameter_of_its_node(env):
    document = yaml.safe_load((CONFIG / f"{env}.yaml").read_text())
    assert set(document) == set(DECLARED)
    for node, params in document.items():
        names = {field.name for field in dataclasses.fields(DECLARED[node])}
        values = params["ros__parameters"]
        assert set(values) <= names, f"{node}: {sorted(set(values) - names)} are not parameters of the node"
        if "env" in values:
            assert values["env"] == env
    assert document["/learner"]["ros__parameters"]["iterations"] == 500  # the paper's budget


def test_goid_params_names_a_bad_value(capsys):
    assert goid_main(["params", "--env", "moon_ant"]) == 2
    err = capsys.readouterr().err
    assert "moon_ant" in err and "point_mass_multipath" in err and len(err.strip().splitlines()) == 1


def test_params_files_have_no_yaml_aliases_ros_cannot_read():
    """rcl's YAML parameter parser knows no anchors; one list shared by two nodes must be written twice."""
    from goid_curriculum.runs.train import TrainOptions, params_document

    document = params_document(TrainOptions(sim_nodes=3), Path("bags/x"), resume=False, bag_path=Path("bags/x/bag"))
    text = yaml.safe_dump(document, sort_keys=False)
    assert "&id" not in text and "*id" not in text
    for env in ENVS:
        assert "&id" not in (CONFIG / f"{env}.yaml").read_text()


def test_every_preset_value_is_a_valid_parameter_of_its_node_and_params_win():
    from goid_curriculum.cli.train_commands import options_from_args
    from goid_curriculum.runs.presets import PRESETS
    from goid_curriculum.runs.train import TrainOptions, node_parameters

    nodes = {"curriculum": CurriculumParameters, "learner": LearnerParameters, "sim": SimParameters}
    for preset, values in PRESETS.items():
        for node, params in values.items():
            fields = {field.name: field for field in dataclasses.fields(nodes[node])}
            for name, value in params.items():
                assert name in fields, f"{preset}: {node} has no parameter {name}"
                verdict = fields[name].metadata["validator"]
                assert verdict is None or verdict(value) is True, f"{preset}: {node}.{name}={value!r}"
    anchor = node_parameters(TrainOptions(preset="anchor", params=("learner.gamma=0.95",)), Path("x"), resume=False)
    assert anchor["sim"]["horizon"] == 500 and anchor["sim"]["evaluate_horizon"] == 400
    assert anchor["learner"]["bootstrap_timeouts"] is False and anchor["learner"]["actor_hidden_sizes"] == [64, 64]
    assert anchor["learner"]["gamma"] == 0.95  # the run's own --param over the preset
    assert anchor["curriculum"]["noise_variance"] == 0.25
    assert node_parameters(TrainOptions(), Path("x"), resume=False)["sim"].get("horizon") is None  # paper: defaults

    class Args:  # what argparse gives `goid train --preset anchor` (every other option unset)
        preset = "anchor"

    options, given = options_from_args(Args())
    assert options.value_baseline == "linear" and given == {"preset": "anchor"}
    Args.value_baseline = "mlp"
    assert options_from_args(Args())[0].value_baseline == "mlp"
    Args.preset = "rllab"
    with pytest.raises(Exception, match="--preset 'rllab' is unknown"):
        options_from_args(Args())
