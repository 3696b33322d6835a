"""The flag adapter: options whose defaults, types and help come from the config dataclasses."""

import argparse
import dataclasses

import pytest

from era.cli.flags import Flag, add_flags, config_from_args, field_help
from era.cli.main import build_parser
from era.eval.config import BenchConfig, RobustnessConfig
from era.reproduce.config import AblationConfig, ReproduceConfig
from era.retrieval.config import IndexConfig, PretrainConfig
from era.train.config import BCConfig, DatasetConfig, PPOConfig
from era.train.refine.config import RefineConfig


def _parser(source, spec):
    p = argparse.ArgumentParser()
    add_flags(p, source, spec)
    return p


def test_defaults_and_types_come_from_the_config_and_build_it_back():
    spec = {"episodes": Flag("episodes", positive=True), "blocks": Flag("blocks"), "failsafe": Flag("switch"),
            "scenario_jitter": Flag("jitter", name="--jitter")}
    p = _parser(BenchConfig, spec)
    args = p.parse_args([])
    assert (args.episodes, args.blocks, args.failsafe, args.jitter) == (10, ["medium", "extreme"], False, 0.0)
    assert config_from_args(BenchConfig, args, spec) == BenchConfig()
    args = p.parse_args(["--episodes", "3", "--blocks", "fork", "--failsafe", "--jitter", "0.5"])
    assert config_from_args(BenchConfig, args, spec, seed=4) == BenchConfig(episodes=3, blocks=("fork",), failsafe=True,
                                                                            scenario_jitter=0.5, seed=4)


def test_an_instance_gives_its_own_values_and_is_replaced_into():
    base = AblationConfig().refine
    spec = {"episodes": Flag("refinement episodes", positive=True)}
    args = _parser(base, spec).parse_args([])
    assert args.episodes == base.episodes == 100
    assert config_from_args(base, args, spec) == base


def test_unset_flags_leave_the_field_to_the_base_config():
    spec = {"capacity": Flag("capacity", positive=True), "label": Flag("label", unset=True)}
    args = _parser(RefineConfig, spec).parse_args([])
    assert args.capacity is None and args.label is None
    assert config_from_args(RefineConfig.improved(), args, spec) == RefineConfig.improved()


def test_help_comes_from_the_field_docstring():
    assert field_help(RobustnessConfig, "episodes") == "episodes per block and condition"
    assert field_help(RefineConfig, "max_steps") == "step limit per refinement episode"
    assert field_help(IndexConfig, "pq_m") == "IVF-PQ sub-quantizers (must divide the latent dimension)"  # acronyms kept
    assert field_help(BenchConfig, "failsafe").startswith("fly every method inside era.controllers.failsafe.Failsafe")
    with pytest.raises(TypeError, match="no docstring"):
        field_help(PretrainConfig, "batch_size")


def test_a_note_adds_what_only_the_command_knows():
    p = _parser(DatasetConfig, {"episodes": Flag(note="paper: 50", unset=True)})
    assert "teacher episodes to fly (paper: 50)" in " ".join(p.format_help().split())


def test_every_generated_help_line_is_its_fields_docstring():
    """A flag types a help line of its own only where it means more or less than its field."""
    from era.cli import bench, common, data, explain, perf, reproduce

    specs = [v for m in (bench, common, data, explain, perf, reproduce) for v in vars(m).values()
             if isinstance(v, dict) and v and all(isinstance(f, Flag) for f in v.values())]
    typed = sorted(name for spec in specs for name, f in spec.items() if f.help and name != "blocks")
    # soak's capacity defaults to the checkpoint's bank; the demo's --max-steps sets three configs; fidelity's
    # --teacher is the one ERA is compared with
    assert typed == ["capacity", "max_steps", "teacher"]


@pytest.mark.parametrize("value, message", [("0", "expected an integer > 0, got 0"), ("x", "expected an integer, got 'x'")])
def test_bad_values_name_the_flag_and_the_value(value, message, capsys):
    with pytest.raises(SystemExit):
        _parser(PPOConfig, {"n_envs": Flag("envs", name="--envs", positive=True)}).parse_args(["--envs", value])
    err = capsys.readouterr().err
    assert "--envs" in err and message in err


def test_the_cli_defaults_are_the_configs():
    """Every default the CLI takes from a config is that config's (no copy that can drift)."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    defaults = lambda cmd: {a.dest: a.default for a in sub[cmd]._actions}  # noqa: E731
    assert defaults("train-bc")["epochs"] == BCConfig.epochs and defaults("train-bc")["seed"] == BCConfig.seed
    assert defaults("train-ppo")["timesteps"] == PPOConfig.timesteps
    assert defaults("bench")["episodes"] == BenchConfig.episodes
    ablate = defaults("ablate")
    assert (ablate["episodes"], ablate["bench_episodes"], ablate["seed"]) == (
        AblationConfig().refine.episodes, AblationConfig().bench.episodes, AblationConfig().bench.seed)
    fields = {f.name: f.default for f in dataclasses.fields(ReproduceConfig)}
    assert tuple(defaults("latency")["batch"]) == fields["latency_batches"]
    assert (defaults("latency")["iterations"], defaults("latency")["warmup"]) == (fields["latency_iterations"],
                                                                                 fields["latency_warmup"])
    assert tuple(defaults("scale")["sizes"]) == fields["scale_sizes"]
    assert tuple(defaults("scale")["index"]) == fields["scale_backends"]
