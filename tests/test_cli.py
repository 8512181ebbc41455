"""The ``torchpilco`` command line: parsing, overrides, the registry and smoke runs."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest
import rerun.chunk
import torch

from torchpilco import cli
from torchpilco.pilco import CHECKPOINT_FILE


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    yield
    torch.set_num_threads(old)


@dataclass
class Toy:
    seed: int = 0
    iterations: int = 1
    propagator: str = "moment_matching"
    out: str = "runs/toy"
    recording: str = "auto"
    resume: bool = False
    progress: bool = True
    rate: float = 0.5
    name: str | None = None
    sizes: tuple[int, ...] = (1, 2)


def test_parse_value_by_field_type():
    assert cli.parse_value("3", int) == 3
    assert cli.parse_value("2.5", float) == 2.5
    assert cli.parse_value("off", bool) is False and cli.parse_value("True", bool) is True
    assert cli.parse_value("none", str | None) is None
    assert cli.parse_value("abc", str | None) == "abc"
    assert cli.parse_value("4,5", tuple[int, ...]) == (4, 5)
    with pytest.raises(ValueError, match="boolean"):
        cli.parse_value("maybe", bool)
    with pytest.raises(ValueError):
        cli.parse_value("x", int)


def test_build_config_overrides_and_errors():
    cfg = cli.build_config(Toy, {"rate": "0.1", "resume": "yes", "name": "a", "sizes": "3"})
    assert cfg == Toy(rate=0.1, resume=True, name="a", sizes=(3,))
    with pytest.raises(ValueError, match="no field 'nope'"):
        cli.build_config(Toy, {"nope": "1"})
    with pytest.raises(ValueError, match="--set rate=fast"):
        cli.build_config(Toy, {"rate": "fast"})


def test_parse_sets_reads_key_value_texts_and_names_a_bad_one():
    assert cli.parse_sets(["rate=0.1", " name = a b ", "sizes=3,4", "rate=0.2", "name="]) == {
        "rate": "0.2",
        "name": "",
        "sizes": "3,4",
    }
    assert cli.parse_sets([]) == {}
    assert cli.parse_sets(["expr=a=b"]) == {"expr": "a=b"}  # split at the first '='
    with pytest.raises(ValueError, match="--set: expected key=value, got 'rate'"):
        cli.parse_sets(["rate"])
    with pytest.raises(ValueError, match="--opt: expected key=value, got '=1'"):
        cli.parse_sets(["=1"], flag="--opt")


@pytest.mark.parametrize(
    ("script", "argv"),
    [
        ("compass_gait_checkpoint", ["--run", "nowhere"]),
        ("compass_gait_model_bias", []),
        ("compass_gait_oracle", []),
        ("compass_gait_study", []),
        ("compass_gait_first_starts", []),
        ("pilco_tasks", []),
    ],
)
@pytest.mark.parametrize(
    ("bad", "says"),
    [("rate", "expected key=value, got 'rate'"), ("nofield=3", "has no field 'nofield'")],
)
def test_benchmarks_refuse_a_bad_set_with_a_usage_error(
    benchmark_script, capsys, script, argv, bad, says
):
    """Every benchmark that takes ``--set`` reads it with :func:`cli.parse_sets` and
    checks the fields before any run: a usage error naming the text, not a traceback."""
    mod = benchmark_script(script)
    with pytest.raises(SystemExit) as exc:
        mod.main([*argv, "--set", bad])
    assert exc.value.code == 2
    assert says in capsys.readouterr().err


@pytest.mark.parametrize(
    "script",
    [
        "compass_gait_study",
        "compass_gait_model_bias",
        "compass_gait_oracle",
        "compass_gait_first_starts",
    ],
)
def test_benchmarks_refuse_fields_that_do_not_fit_together(
    benchmark_script, capsys, tmp_path, script
):
    """Fields that parse but fail :meth:`CompassGaitConfig.validate` together are a
    usage error before anything runs, not a traceback from inside the first run (or a
    worker)."""
    mod = benchmark_script(script)
    out = str(tmp_path / ("out.jsonl" if script == "compass_gait_first_starts" else "out"))
    argv = ["--out", out] if script in ("compass_gait_study", "compass_gait_first_starts") else []
    with pytest.raises(SystemExit) as exc:
        mod.main([*argv, "--set", "test_starts=3"])
    assert exc.value.code == 2
    assert "success_min must be in [1, test_starts=3], got 9" in capsys.readouterr().err


def test_first_starts_set_overrides_its_base_settings(benchmark_script):
    """The first-starts screen's base (the walk preset with ``exploration=-0.75``) gives
    way to ``--set``, the bonus included (it used to clash with it)."""
    mod = benchmark_script("compass_gait_first_starts")
    assert mod.job_config(3, 2, []).exploration == -0.75
    cfg = mod.job_config(3, 2, ["exploration=0", "gp_mean=linear"])
    assert (cfg.exploration, cfg.gp_mean, cfg.seed, cfg.iterations) == (0.0, "linear", 3, 2)


def test_registry_flags_reach_the_config(capsys):
    seen = {}

    def run(config):
        seen["config"] = config

    cli.register("toy", Toy, run)
    try:
        argv = ["toy", "--seed", "7", "--iterations", "3", "--resume", "--out", "d"]
        argv += ["--recording", "r.rrd", "--propagator", "particles", "--no-progress"]
        argv += ["--set", "rate=2", "--threads", "1"]
        assert cli.main(argv) == 0
        expected = Toy(7, 3, "particles", "d", "r.rrd", True, False, 2.0)
        assert seen["config"] == expected
        assert torch.get_num_threads() == 1
        # --show-config prints and does not run
        seen.clear()
        assert cli.main(["toy", "--show-config", "--set", "name=x"]) == 0
        assert "name='x'" in capsys.readouterr().out and not seen
        assert cli.main(["list"]) == 0
        listing = capsys.readouterr().out
        assert "toy: Toy" in listing and "cartpole: CartPoleConfig" in listing
    finally:
        cli.EXPERIMENTS.pop("toy")


def test_compass_gait_study_flags_reach_the_config(capsys):
    """``torchpilco compass-gait --seeds 0-9 --backend ray --workers 4`` sets the study fields;
    the study flags are refused for an experiment without them."""
    assert cli.main(["compass-gait", "--seeds", "0-9", "--backend", "ray", "--workers", "4",
                     "--show-config"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "seeds='0-9'" in out and "backend='ray'" in out and "workers=4" in out
    with pytest.raises(SystemExit) as err:
        cli.main(["cartpole", "--seeds", "0-3", "--show-config"])
    assert err.value.code == 2
    assert "has no field 'seeds'" in capsys.readouterr().err
    # --branch: a run that goes on from another run's checkpoint
    assert cli.main(["compass-gait", "--branch", "runs/a/checkpoint_3.pt", "--show-config"]) == 0
    assert "branch='runs/a/checkpoint_3.pt'" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli.main(["pendulum", "--branch", "x.pt", "--show-config"])
    assert "has no field 'branch'" in capsys.readouterr().err


def test_summary_line_of_a_run_and_of_a_study(capsys):
    """The last line names a run's result, or a study's success rate and medians."""
    summaries = {
        "run": {"task": "toy", "solved": True, "solved_at_seconds": 12.100000000000001,
                "iterations": 3, "data_seconds": 9.0, "stopped_by_wall_time": False},
        "study": {"task": "toy-study", "success_rate": 0.5, "median_solved_model_seconds": None,
                  "median_seconds_at_success": 12.0, "iterations": 4, "data_seconds": 30.0},
    }  # fmt: skip
    lines = {
        "run": "task=toy solved=True solved_at_seconds=12.1 iterations=3 data_seconds=9 "
        "stopped_by_wall_time=False",
        "study": "task=toy-study success_rate=0.5 median_solved_model_seconds=None "
        "median_seconds_at_success=12 iterations=4 data_seconds=30",
    }

    class Result:
        def __init__(self, summary):
            self.summary = summary

    for name, summary in summaries.items():
        cli.register("toy", Toy, lambda config, s=summary: Result(s))
        try:
            assert cli.main(["toy", "--no-progress"]) == 0
        finally:
            cli.EXPERIMENTS.pop("toy")
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line == lines[name], name


def test_module_entry_point_is_the_command_line(capsys):
    """``python -m torchpilco.experiments.compass_gait`` takes ``torchpilco compass-gait``'s flags."""
    from torchpilco.experiments import compass_gait

    assert compass_gait.main(["--preset", "walk", "--seeds", "0-3", "--show-config"]) == 0
    out = capsys.readouterr().out
    assert "toe_off_impulse=5.0" in out and "seeds='0-3'" in out
    with pytest.raises(SystemExit) as err:
        compass_gait.main(["--preset", "run"])
    assert err.value.code == 2


def test_preset_flag_sets_the_fields_under_set_and_the_flags(capsys):
    """``--preset walk`` applies compass-gait's ``PRESETS["walk"]``; ``--set`` and the named
    flags override it; an unknown preset, or one for an experiment without presets, is named."""
    argv = ["compass-gait", "--preset", "walk", "--set", "num_particles=30", "--iterations", "4"]
    assert cli.main([*argv, "--show-config"]) == 0
    out = capsys.readouterr().out
    assert "toe_off_impulse=5.0" in out and "velocity_term='hip_speed'" in out
    assert "num_particles=30" in out and "iterations=4" in out
    for command, preset, message in (
        (
            "compass-gait",
            "run",
            "compass-gait has no preset 'run'; its presets are ['strong_push', 'walk']",
        ),
        ("cartpole", "walk", "cartpole has no preset 'walk'; its presets are []"),
    ):
        with pytest.raises(SystemExit) as err:
            cli.main([command, "--preset", preset, "--show-config"])
        assert err.value.code == 2
        assert message in capsys.readouterr().err
    assert cli.main(["list"]) == 0
    assert "--preset walk: toe_off_impulse=5" in capsys.readouterr().out


def test_parser_errors_exit_with_usage():
    with pytest.raises(SystemExit) as err:
        cli.main(["cartpole", "--set", "num_basis=many"])
    assert err.value.code == 2
    with pytest.raises(SystemExit):
        cli.main(["cartpole", "--set", "no_equals_sign"])
    with pytest.raises(SystemExit):
        cli.main(["cartpole", "--propagator", "magic"])
    with pytest.raises(SystemExit):
        cli.main(["unknown-experiment"])
    assert cli.main([]) == 2  # no experiment: help


_TINY_PENDULUM = [
    "--no-progress",
    "--threads",
    "1",
    "--set",
    "horizon=5",
    "--set",
    "initial_random_steps=6",
    "--set",
    "policy_iterations=2",
    "--set",
    "policy_max_evals=3",
    "--set",
    "fit_max_iter=10",
    "--set",
    "num_basis=3",
    "--set",
    "test_episodes=1",
]


def _entities(path) -> set[str]:
    return {c.entity_path for c in rerun.chunk.RrdReader(str(path)).stream()}


def test_pendulum_smoke_run_checkpoint_recording_and_resume(tmp_path, capsys):
    out = tmp_path / "pend"
    assert cli.main(["pendulum", "--iterations", "1", "--out", str(out)] + _TINY_PENDULUM) == 0
    assert (out / CHECKPOINT_FILE).exists() and (out / "run.rrd").exists()
    assert "task=pendulum" in capsys.readouterr().out
    assert "/iterations/001/state/theta/actual" in _entities(out / "run.rrd")
    # continue the same run to two iterations
    argv = ["pendulum", "--iterations", "2", "--out", str(out), "--resume"] + _TINY_PENDULUM
    assert cli.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["iterations"] == 2
    assert summary["learning_curve"]["data_seconds"] == pytest.approx([0.3, 0.55])
    assert len(summary["test_mean_returns"]) == 2
    ents = _entities(out / "run.rrd")  # the resumed recording holds both iterations
    assert {"/iterations/001/cost/incurred", "/iterations/002/cost/incurred"} <= ents


def test_cartpole_smoke_run(tmp_path):
    out = tmp_path / "cp"
    rrd = tmp_path / "cp.rrd"
    argv = ["cartpole", "--iterations", "1", "--out", str(out), "--recording", str(rrd)]
    argv += ["--no-progress", "--threads", "1", "--set", "horizon_seconds=0.3"]
    argv += ["--set", "initial_random_seconds=0.5", "--set", "num_basis=3"]
    argv += ["--set", "policy_iterations=2", "--set", "policy_max_evals=3"]
    argv += ["--set", "fit_max_iter=10", "--propagator", "particles", "--set", "num_particles=20"]
    assert cli.main(argv) == 0
    assert (out / CHECKPOINT_FILE).exists() and rrd.exists() and not (out / "run.rrd").exists()
    ents = _entities(rrd)
    assert {"/iterations/001/cartpole", "/iterations/001/state/theta/mean"} <= ents
    assert "/learning_curve/predicted" in ents


# -- the experiments' pieces -------------------------------------------------------------------
def test_make_propagator_by_name():
    import torchpilco as tp
    from torchpilco.experiments import PROPAGATORS, make_propagator

    kinds = {name: type(make_propagator(name, num_particles=7, seed=2)) for name in PROPAGATORS}
    assert kinds == {
        "moment_matching": tp.MomentMatching,
        "particles": tp.ParticleSampling,
        "linearization": tp.Linearization,
    }
    assert make_propagator("particles", num_particles=7).num_particles == 7
    with pytest.raises(ValueError, match="unknown propagator"):
        make_propagator("unscented")


@pytest.mark.parametrize(("k", "n"), [(0, 10), (7, 10), (9, 10), (10, 10), (41, 100), (1, 3)])
def test_success_interval_is_wilsons(k, n):
    from scipy.stats import binomtest

    from torchpilco.experiments import success_interval

    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = success_interval(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)
    assert 0 <= lo <= k / n <= hi <= 1


def test_success_interval_refuses_bad_counts():
    from torchpilco.experiments import success_interval

    with pytest.raises(ValueError, match="trials must be positive"):
        success_interval(0, 0)
    with pytest.raises(ValueError, match=r"successes must be in \[0, 10\]"):
        success_interval(11, 10)


def test_pendulum_wrapper_observes_the_state():
    import math

    import numpy as np

    from torchpilco.experiments.pendulum import PendulumStateObservation, make_env

    env = make_env(start="down", start_std=0.1)
    assert isinstance(env, PendulumStateObservation) and env.dt == 0.05
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,) and abs(obs[0] - math.pi) < 0.5
    np.testing.assert_array_equal(obs, env.unwrapped.state)
    obs, *_ = env.step(np.array([1.0], dtype=np.float32))
    np.testing.assert_array_equal(obs, env.unwrapped.state)
    obs, _ = make_env().reset(seed=1)  # Gymnasium's own reset: uniform angle, |thdot| <= 1
    assert abs(obs[0]) <= math.pi and abs(obs[1]) <= 1.0
    with pytest.raises(ValueError, match="start"):
        make_env(start="sideways")


def test_pendulum_planning_distributions():
    import math

    import torchpilco as tp
    from torchpilco.experiments.pendulum import PendulumConfig, make_learner

    mm = make_learner(PendulumConfig(progress=False))  # x0 = "auto": the mixture
    assert not isinstance(mm.initial_state, tp.Particles)
    assert mm.initial_state.mean.shape == (8, 2)
    down = make_learner(PendulumConfig(progress=False, x0="down"))
    assert down.initial_state.mean.tolist() == [math.pi, 0.0]
    pt = make_learner(PendulumConfig(progress=False, propagator="particles", num_particles=64))
    assert isinstance(pt.initial_state, tp.Particles)  # the reset distribution's particles
    s = pt.initial_state.samples
    assert s.shape == (64, 2) and s[:, 0].abs().max() <= math.pi and s[:, 1].abs().max() <= 1
    with pytest.raises(ValueError, match="needs propagator='particles'"):
        make_learner(PendulumConfig(progress=False, x0="uniform"))
    with pytest.raises(ValueError, match="x0 must be"):
        make_learner(PendulumConfig(progress=False, x0="top"))
    # the mixture: K cells over the angle whose moments are the reset distribution's
    mix = make_learner(PendulumConfig(progress=False, x0="mixture", x0_components=6))
    x0 = mix.initial_state
    assert x0.mean.shape == (6, 2) and x0.cov.shape == (6, 2, 2)
    m = tp.distributions.mixture_moments(x0)
    torch.testing.assert_close(m.mean, torch.zeros(2, dtype=torch.float64))
    torch.testing.assert_close(
        m.cov, torch.diag(torch.tensor([math.pi**2 / 3, 1 / 3], dtype=torch.float64))
    )
    assert mix.policy.centres.shape[0] == 30
    with pytest.raises(ValueError, match="Gaussian propagators"):
        make_learner(PendulumConfig(progress=False, x0="mixture", propagator="particles"))


def test_run_from_argv_names_a_bad_argument():
    from torchpilco.experiments import run_from_argv
    from torchpilco.experiments.biped_model import BipedModelConfig

    with pytest.raises(SystemExit, match="key=value overrides of BipedModelConfig"):
        run_from_argv(BipedModelConfig, lambda cfg: None, ["--bogus"])


def test_the_readmes_main_job_is_a_valid_command(capsys):
    """The README's first Quickstart command ends in a ``torchpilco`` command line that
    parses (checked with ``--show-config``, which runs nothing)."""
    import shlex
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = readme.split("## Quickstart", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    main_job = next(line for line in block.splitlines() if "torchpilco " in line)
    args = shlex.split(main_job.split("&& torchpilco ", 1)[1])
    assert args[0] == "compass-gait"
    assert cli.main([*args, "--show-config"]) == 0
    out = capsys.readouterr().out
    assert "max_wall_seconds=540.0" in out and "toe_off_impulse=7.0" in out
