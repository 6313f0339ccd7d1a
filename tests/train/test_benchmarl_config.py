"""The benchmarl engine's configuration and command line (no BenchMARL needed: these run in the
main environment; tests/train/test_benchmarl.py trains in .venv-benchmarl)."""

from __future__ import annotations

import importlib.util

import pytest

from train.benchmarl_config import BenchmarlConfig
from train.cli import build_parser, main


@pytest.mark.parametrize(("field", "value", "message"), [
    ("algorithm", "qmix", "algorithm must be one of mappo, ippo, masac"),
    ("frames", 0, "frames must be an integer >= 1"),
    ("frames_per_batch", 1.5, "frames_per_batch must be an integer >= 1"),
    ("minibatch_size", 5000, r"minibatch_size \(5000\) must be <= frames_per_batch \(4096\)"),
    ("n_envs", 0, "n_envs must be an integer >= 1"),
    ("normalize_reward", "yes", "normalize_reward must be a bool"),
    ("vec_backend", "serial", "vec_backend must be one of batched, per_copy"),
    ("frames_per_batch", 1000, r"frames_per_batch \(1000\) must be a multiple of n_envs \(64\)"),
    ("gamma", 1.5, r"gamma must be in \(0, 1\]"),
    ("pairs", 0, "pairs"),
])
def test_bad_values_are_refused_by_name(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        BenchmarlConfig(**{field: value})


def test_round_trip_and_iterations() -> None:
    config = BenchmarlConfig(frames=4100, n_envs=10, frames_per_batch=1000, minibatch_size=500)
    assert config.iterations == 5
    assert BenchmarlConfig.from_dict(config.as_dict()) == config
    assert config.train_config().pairs == config.pairs


def test_train_options_map_to_the_engine() -> None:
    """--timesteps and --batch-size count agent-steps (as on the SB3 path): 2N per env step."""
    from train.benchmarl_config import config_from_args

    args = build_parser().parse_args(
        ["train", "--engine", "benchmarl", "--algorithm", "ippo", "--pairs", "2",
         "--timesteps", "10000", "--batch-size", "400", "--n-epochs", "3",
         "--frames-per-batch", "500", "--n-envs", "5", "--vec-backend", "per_copy",
         "--uav-model", "dynamic", "--torch-threads", "2"])
    config = config_from_args(args)
    assert (config.algorithm, config.pairs, config.uav_model) == ("ippo", 2, "dynamic")
    assert (config.n_envs, config.vec_backend, config.frames_per_batch) == (5, "per_copy", 500)
    assert (config.frames, config.minibatch_size, config.minibatch_iters) == (2500, 100, 3)
    assert config.out == BenchmarlConfig.out  # not the SB3 default folder
    assert config.torch_threads == 2


@pytest.mark.skipif(importlib.util.find_spec("benchmarl") is not None,
                    reason="BenchMARL is installed here")
def test_without_benchmarl_the_cli_names_the_extra(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--engine", "benchmarl", "--timesteps", "100"]) == 2
    assert "pip install 'aeroground[benchmarl]'" in capsys.readouterr().err


@pytest.mark.parametrize("extra", [[], ["--pairs", "3"]])
def test_resume_is_refused_by_name(capsys: pytest.CaptureFixture[str], tmp_path,
                                   extra: list[str]) -> None:
    assert main(["train", "--engine", "benchmarl", "--resume", str(tmp_path), *extra]) == 2
    assert "--resume is not available with --engine benchmarl" in capsys.readouterr().err


def test_policy_list_takes_benchmarl_directories() -> None:
    from train.cli import policy_list

    assert policy_list("nominal,benchmarl:runs/x/policy") == ("nominal", "benchmarl:runs/x/policy")
    with pytest.raises(Exception, match="benchmarl:DIR"):
        policy_list("benchmarl:")
