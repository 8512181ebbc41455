"""The torch port of the compass gait in benchmarks/compass_gait_oracle.py against the env."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os

import numpy as np
import pytest
import torch

from torchpilco.distributions import Gaussian
from torchpilco.experiments import compass_gait as cg
from torchpilco.experiments import make_propagator

_PATH = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "compass_gait_oracle.py")


def _script(name: str):
    """A benchmark script as a module (benchmarks/ is not a package)."""
    path = os.path.join(os.path.dirname(_PATH), f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None, path
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def oracle():
    return _script("compass_gait_oracle")


@pytest.mark.parametrize("toe_off_impulse", [0.0, 3.0])
def test_true_model_matches_the_env_one_step(oracle, toe_off_impulse):
    """One control period of the port from the env's own states, along a reference walk:
    smooth periods to integration accuracy, periods with a heel strike to 1e-3; with and
    without the push-off."""
    cfg = cg.CompassGaitConfig(
        coordinates="stance_swing", progress=False, toe_off_impulse=toe_off_impulse
    )
    env = cg.make_env(cfg)
    model = oracle.TrueCompassGait(env.unwrapped.params, cfg.dt)
    obs, _ = env.reset(seed=cfg.test_seed)
    smooth, strike, steps = [], [], 0
    for _ in range(40):
        u = cg.reference_controller(obs)
        pred = model.step(torch.tensor(obs)[None], torch.tensor([u]))[0].numpy()
        obs, _, terminated, _, info = env.step(np.array([u]))
        err = float(np.abs(pred - obs).max())
        (strike if info["steps"] != steps else smooth).append(err)
        steps = info["steps"]
        assert not terminated
    env.close()
    assert len(strike) >= 4
    assert max(smooth) < 1e-5
    assert max(strike) < 1e-3
    # the model interface the particle propagator uses: Delta and a zero variance
    xu = torch.tensor([[-0.3, 0.3, 1.5, -0.8, 2.0]])
    d, v = model.posterior(xu)
    assert d.shape == v.shape == (1, 4) and torch.all(v == 0)


def test_fallen_state_costs_one(oracle):
    cfg = cg.CompassGaitConfig(coordinates="stance_swing", progress=False)
    model = oracle.TrueCompassGait(cg.make_env(cfg).unwrapped.params, cfg.dt)
    # hip far below 0.7 m; upright stance leg but the swing leg past the vertical
    x = torch.tensor([[1.0, -0.5, 2.0, 1.0], [0.05, -2.0, 1.5, -5.0]])
    y = model.step(x, torch.tensor([5.0, 5.0]))
    assert torch.equal(y, model.lying.expand(2, 4))
    assert torch.equal(model.step(y, torch.tensor([5.0, 5.0])), y)
    assert torch.all(cg.make_cost(cfg)(y) > 1 - 1e-5)  # what a fall costs in the evaluation


def test_model_bias_script_starts_from_the_imitated_walker(capsys):
    """``compass_gait_model_bias.py --init imitate``: the policy fitted to the hand-made
    walker walks before the search (the start the script reports), in stance/swing only."""
    mod = _script("compass_gait_model_bias")
    args = ["--horizon", "1", "--episodes", "1", "--init", "imitate", "--policy-iterations", "1"]
    threads = torch.get_num_threads()
    try:
        mod.main(args)  # sets one torch thread for itself
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out.splitlines()
    start = [ln for ln in out if ln.startswith("start:")]
    assert len(start) == 1
    # the search's own account: its objective before and after, and its evaluations
    assert sum(ln.startswith("L-BFGS: objective ") and "evaluations" in ln for ln in out) == 1
    successes = int(start[0].split("successes")[0].split(";")[-1].split("/")[0])
    assert successes >= 5  # the reference walker itself: 9 of 10
    with pytest.raises(SystemExit):
        mod.main(["--init", "imitate", "--coordinates", "left_right"])


def test_cmaes_loop_resumes_where_it_stopped(oracle, tmp_path):
    """``--loop`` checkpoints every iteration: a run stopped after one iteration and
    resumed gives the rows of the uninterrupted run (across a change of the horizon
    stage); a resume needs a checkpoint of the same horizons, written whole."""
    pytest.importorskip("cma")
    cfg = cg.CompassGaitConfig(
        coordinates="stance_swing", propagator="particles", num_particles=3, smoke=True
    ).effective()

    def run(iterations, out=None, resume=False):
        loop = oracle.cmaes_loop(cfg, iterations, 2, 4, 0.3, True, [0.2, 0.3], out, resume)
        return list(loop)

    straight = run(2)
    assert [r["horizon"] for r in straight] == [0.2, 0.3]  # the stage moved on
    first = run(1, str(tmp_path))
    assert (tmp_path / oracle.LOOP_FILE).exists()
    resumed = run(2, str(tmp_path), resume=True)
    assert [r.pop("resumed", False) for r in resumed] == [True, False]
    assert first == resumed[:1]
    for a, b in zip(straight, resumed, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key
    with pytest.raises(FileNotFoundError, match="no loop checkpoint"):
        run(2, str(tmp_path / "empty"), resume=True)
    with pytest.raises(ValueError, match="horizons"):
        list(oracle.cmaes_loop(cfg, 2, 2, 4, 0.3, True, [0.2], str(tmp_path), True))
    # stopped after the learner's checkpoint but before loop.json: refused, not garbled
    loop_json = (tmp_path / oracle.LOOP_FILE).read_text()
    run(3, str(tmp_path), resume=True)
    (tmp_path / oracle.LOOP_FILE).write_text(loop_json)
    with pytest.raises(ValueError, match="at iteration 3 but"):
        run(4, str(tmp_path), resume=True)


def test_model_bias_script_probes_the_gradient(capsys):
    """``--probe-gradient``: per propagator and horizon, the objective's change along its
    negative gradient over the predicted change; about 1 for small steps on a 1 s horizon
    (the objective follows its gradient there), and the policy is left where it was."""
    mod = _script("compass_gait_model_bias")
    args = ["--horizon", "1", "--episodes", "1", "--init", "imitate", "--probe-gradient"]
    threads = torch.get_num_threads()
    try:
        learner = mod.main(args + ["--particles", "5"])
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out.splitlines()
    rows = [ln for ln in out if " 1 s: objective " in ln]
    assert [r.split(" 1 s")[0].strip() for r in rows] == ["particles (5)", "moment matching"]
    for r in rows:
        ratios = [float(v) for v in r.split(";")[-1].split()]
        assert len(ratios) == len(_script("gradient_probe").PROBE_STEPS)
        assert abs(ratios[1] - 1) < 0.2  # t = 1e-7
    assert not any(ln.startswith("L-BFGS") for ln in out)  # no search
    assert learner.horizon == 10


def test_model_bias_script_probes_the_gradient_estimators(capsys):
    """``--probe-estimators``: per estimator and horizon, the cosine between the gradient
    estimates of four seeds (well above 0 on a 1 s horizon, where the particle objective
    is smooth: 0.55 and 0.80 here) and the evaluation objective's change along them."""
    mod = _script("compass_gait_model_bias")
    args = ["--horizon", "1", "--episodes", "8", "--init", "imitate", "--probe-estimators"]
    threads = torch.get_num_threads()
    try:
        learner = mod.main(args + ["--particles", "50", "--eval-particles", "100"])
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out.splitlines()
    rows = [ln for ln in out if " 1 s: objective " in ln]
    names = [r.split(" 1 s")[0].strip() for r in rows]
    assert names == ["reparameterization", "total_propagation"]
    for r in rows:
        cosine = float(r.split("cosine ")[1].split(";")[0])
        assert cosine > 0.3
        changes = [float(v) for v in r.split(";")[-1].split()]
        assert len(changes) == len(_script("gradient_probe").DESCENT_STEPS)
        assert changes[0] < 0  # a small step along the estimates goes downhill
    assert learner.horizon == 10


def test_true_dynamics_port_has_the_push_off_impact(oracle):
    """The port's floating-base push-off impact equals the env's ``toe_off_impact_map`` to
    rounding, is the plain impact at ``P = 0``, and is differentiable."""
    from walkers.compass_gait import CompassGaitParams, impact_map, toe_off_impact_map

    rng = np.random.default_rng(0)
    y = np.column_stack(
        [rng.uniform(0.1, 0.3, 8), rng.uniform(-0.3, -0.1, 8), rng.normal(0, 1, (8, 2))]
    )
    for P in (0.0, 3.0):
        params = CompassGaitParams(toe_off_impulse=P)
        true = oracle.TrueCompassGait(params, 0.1)
        got = true._toe_off_impact(torch.tensor(y)).numpy()
        np.testing.assert_allclose(got, toe_off_impact_map(y, params), atol=1e-12)
        if P == 0.0:
            np.testing.assert_allclose(got, impact_map(y, params), atol=1e-12)
    yt = torch.tensor(y[:2], requires_grad=True)
    true._toe_off_impact(yt).sum().backward()
    assert yt.grad is not None and torch.isfinite(yt.grad).all()


# -- benchmarks/compass_gait_checkpoint.py ---------------------------------------------------


def test_checkpoint_diagnosis_of_a_smoke_run(tmp_path):
    """The script on a one-iteration run: its true curve is the walks' cost per step, both
    propagators start at the true cost of the narrow p(x_0), and the options apply."""
    check = _script("compass_gait_checkpoint")
    out = tmp_path / "run"
    cfg = cg.CompassGaitConfig(
        out=str(out), smoke=True, progress=False, iterations=1, stop_when_solved=False,
        recording="none",
    )  # fmt: skip
    cg.run(cfg)
    png, js = tmp_path / "check.png", tmp_path / "check.json"
    argv = ["--run", str(out), "--starts", "3", "--particles", "50", "--refit"]
    row = check.main(
        [*argv, "--png", str(png), "--json", str(js), "--start-predictions", "2", "--mean-path"]
    )
    assert png.stat().st_size > 0 and json.loads(js.read_text())["starts"] == 3
    T = cfg.effective().horizon
    assert set(row["curves"]) == {
        "true walker",
        "checkpoint's GP: moment_matching",
        "checkpoint's GP: particles",
        "refitted GP: moment_matching",
        "refitted GP: particles",
    }
    assert all(len(c) == T + 1 for c in row["curves"].values())
    # the true curve: the library's trajectory cost of the same walks, per step
    learner = check.load_learner(check.load_config(str(out), {}), str(out / "checkpoint.pt"))
    env = cg.make_env(cfg.effective())
    seconds = cfg.effective().test_seconds  # the script's walks: the success test's
    walks = [cg.walk(env, learner._policy_action, seconds, seed=50_000 + i) for i in range(3)]
    costs = [cg.trajectory_cost(learner.cost, w["states"], T) for w in walks]
    env.close()
    assert np.mean(row["curves"]["true walker"]) == pytest.approx(np.mean(costs), rel=1e-12)
    # the single starts: their states and outcomes, and each model's prediction from each
    assert row["starts_x0"] == [w["states"][0].tolist() for w in walks]
    assert row["starts_walked"] == [cg.walk_succeeded(w, cfg.effective()) for w in walks]
    assert row["starts_time"] == [w["time"] for w in walks]
    walked = sum(row["starts_walked"])
    learner.propagator = make_propagator("moment_matching")
    for name in ("checkpoint's GP", "refitted GP"):
        rows = row["start_predictions"][name]
        assert len(rows) == min(2, walked) + min(2, 3 - walked)
        for r in rows:
            i = r["index"]
            assert r["success"] == row["starts_walked"][i]
            assert r["true"] == pytest.approx(costs[i], rel=1e-12)
            assert r["time"] == row["starts_time"][i]
        if name == "checkpoint's GP":
            x0 = torch.tensor(row["starts_x0"][rows[0]["index"]])
            start = Gaussian(x0, 1e-8 * torch.eye(x0.numel(), dtype=torch.float64))
            with torch.no_grad():
                mm = learner.predict(initial_state=start)[1].mean().item()
            assert rows[0]["moment_matching"] == pytest.approx(mm, rel=1e-10)
    # the mean paths: from the first start; one step of the GP's mean is moment
    # matching's from (nearly) that point
    paths = row["mean_paths"]
    assert set(paths) == {"true walker", "checkpoint's GP: mean", "refitted GP: mean"}
    for name, path in paths.items():
        assert path[0] == pytest.approx(row["starts_x0"][0], abs=1e-12), name
        assert len(path) <= T + 1 and (name == "true walker" or len(path) == T + 1)
    x0 = torch.tensor(row["starts_x0"][0])
    point = Gaussian(x0, 1e-12 * torch.eye(x0.numel(), dtype=torch.float64))
    with torch.no_grad():
        step = learner.predict(initial_state=point)[0][1].mean
    assert paths["checkpoint's GP: mean"][1] == pytest.approx(step.tolist(), rel=1e-6, abs=1e-9)
    for name, c in row["curves"].items():
        assert c[0] == pytest.approx(row["curves"]["true walker"][0], abs=0.05), name
    assert 0 <= row["successes"] <= 3
    assert row["wilson_95"][0] <= row["success_rate"] <= row["wilson_95"][1]
    # another horizon (one step), and the best trial's policy
    row = check.main(["--run", str(out), "--starts", "1", "--particles", "10", "--horizon",
                      "0.1", "--policy", "best"])  # fmt: skip
    assert all(len(c) == 2 for c in row["curves"].values())
    # a search of the script's own on the refitted GP, from a fresh policy: what it
    # measures is the policy found, which it saves
    quick = ["--set", "policy_iterations=2", "policy_max_evals=3"]
    saved = tmp_path / "policy.pt"
    few = ["--run", str(out), "--starts", "1", "--particles", "10", "--horizon", "0.3"]
    row = check.main([*few, "--search", "--search-from", "random", "--save-policy", str(saved),
                      *quick])  # fmt: skip
    assert row["search"]["from"] == "random" and row["search"]["evaluations"] >= 1
    assert row["search"]["objective_after"] <= row["search"]["objective_before"]
    assert set(row["curves"]) == {
        "true walker", "refitted GP: moment_matching", "refitted GP: particles"
    }  # fmt: skip
    # from the saved policy: the same GP, so its objective is where the first search ended
    again = check.main([*few, "--search", "--search-from", str(saved), *quick])
    assert again["search"]["objective_before"] == pytest.approx(
        row["search"]["objective_after"], rel=1e-10
    )
    assert check.main(few)["search"] == {}
    with pytest.raises(SystemExit, match="longer than the test's walks"):
        check.main(
            ["--run", str(out), "--horizon", "5", "--set", "smoke=false", "test_seconds=0.5"]
        )
    best = check.load_learner(learner_cfg := check.load_config(str(out), {}),
                              str(out / "checkpoint.pt"), "best")  # fmt: skip
    trainable = [p for p in best.policy.parameters() if p.requires_grad]
    for p, v in zip(trainable, best.best_trial["params"], strict=True):
        assert torch.equal(p, v)
    assert learner_cfg.smoke
    # an unfinished run: its config.json; a folder without settings is refused
    (out / "summary.json").unlink()
    assert check.load_config(str(out), {}) == learner_cfg
    with pytest.raises(FileNotFoundError, match="settings are unknown"):
        check.load_config(str(tmp_path), {})
    with pytest.raises(ValueError, match="policy must be"):
        check.load_learner(learner_cfg, str(out / "checkpoint.pt"), "first")


def test_oracle_check_policy_tests_further_starts(oracle):
    """``--check-starts N``: the success test on N starts from seed 50000 on, with its interval."""
    cfg = cg.CompassGaitConfig(
        progress=False, test_seconds=1.0, success_steps=1, success_distance=0.1
    )
    learner = cg.make_learner(cfg)
    row = oracle.check_policy(learner, cfg, 3)
    ref = cg.evaluate_policy(
        cg._policy_fn(learner),
        dataclasses.replace(cfg, test_starts=3, test_seed=50_000),
        learner.cost,
    )
    assert row["check_starts"] == 3 and row["check_successes"] == ref["successes"]
    assert row["check_interval"] == ref["success_interval"]
    with pytest.raises(SystemExit, match="check-starts"):
        oracle.main(["--check-starts", "-1"])


# -- benchmarks/compass_gait_strike_input.py -------------------------------------------------


def test_strike_script_labels_the_recorded_strikes_and_branches(tmp_path):
    """The script's re-simulated strikes are those the run recorded from the env; its
    labelled checkpoint branches into a run with the strike input; the checkpoint script
    measures a strike-input run by particles only."""
    strike = _script("compass_gait_strike_input")
    check = _script("compass_gait_checkpoint")
    out = tmp_path / "run"
    cfg = cg.CompassGaitConfig(
        out=str(out), progress=False, iterations=1, stop_when_solved=False, recording="none",
        toe_off_impulse=3.0, initial_random_seconds=1.0, policy_iterations=2, fit_max_iter=5,
        horizon_seconds=0.5, test_starts=1, success_min=1, test_seconds=0.5,
    )  # fmt: skip
    cg.run(cfg)
    labelled = tmp_path / "events.pt"
    row = strike.main(["--run", str(out), "--starts", "2", "--seconds", "1", "--fit-iter",
                       "3", "--write-events", str(labelled)])  # fmt: skip
    recorded = torch.load(out / "checkpoint.pt", weights_only=True)["episodes"]
    relabelled = torch.load(labelled, weights_only=True)["episodes"]
    assert row["worst_match"] < 1e-6 and row["strikes"] >= 1
    for a, b in zip(recorded, relabelled, strict=True):
        assert torch.equal(a["events"], b["events"])
    assert set(row["noise_std"]) == {
        "without the strike", "with the strike", "with the first-order guess"
    }  # fmt: skip
    d = row["decisions"]
    assert d["hits"] + d["misses"] == d["strikes"] and d["periods"] > 0
    # branch into the strike input (particles), then the checkpoint script on it
    res = cg.run(dataclasses.replace(cfg, out=str(tmp_path / "b"), branch=str(labelled),
                                     strike_input=True, propagator="particles",
                                     num_particles=20, iterations=2))  # fmt: skip
    assert res.learner.model.train_inputs.shape[1] == 6  # [x; e; u]
    row = check.main(["--run", str(tmp_path / "b"), "--starts", "2", "--particles", "20"])
    assert set(row["curves"]) == {"true walker", "checkpoint's GP: particles"}
    # the run without the input measured as one with it: its data, a GP fitted afresh
    row = check.main(["--run", str(out), "--starts", "2", "--particles", "20", "--set",
                      "strike_input=true", "propagator=particles", "num_particles=20"])  # fmt: skip
    assert set(row["curves"]) == {"true walker", "checkpoint's GP: particles"}


def test_standing_script_finds_the_stands_and_holds_them():
    """benchmarks/compass_gait_standing.py: the stands are equilibria, the LQR holds them."""
    from walkers.compass_gait import CompassGaitParams, swing_dynamics

    standing = _script("compass_gait_standing")
    params = CompassGaitParams()
    for angle in (0.0, -0.4):
        x, u = standing.stand(params, angle)
        np.testing.assert_allclose(swing_dynamics(x, u, params), 0.0, atol=1e-12)
        poles, K, radius = standing.lqr(params, x, u, 0.1)
        assert poles.real.max() > 3.0 and radius < 1.0  # unstable, stabilised
        c = standing.outcomes(x, u, K, 0.001, 3, 0.1, 2.0)
        assert c["stood"] >= 2 and sum(c.values()) == 3
    assert standing.main(["--starts", "1", "--spreads", "0.001", "--seconds", "0.5"]) == 0
