"""The heel strike as an input of the GP: how much of the model's noise it explains.

For one checkpoint of a ``torchpilco compass-gait`` run (``--run DIR``, ``checkpoint.pt``
or ``--checkpoint``), this script

1. labels every transition of the checkpoint's episodes with the heel strikes it held,
   by simulating it again from its state and torque (with either leg in stance, the one
   that reproduces the next state; ``--write-events OUT.pt`` saves the checkpoint with
   these ``events``, so that a run recorded without ``strike_input`` can be branched
   into one with it: ``torchpilco compass-gait --branch OUT.pt --set strike_input=true``);
2. fits the GP to the checkpoint's data three ways: over ``[x; u]`` (the run's inputs
   without the strike), over ``[x; e; u]`` with the strike ``e`` as labelled, and over
   ``[x; e~; u]`` with ``e~`` the first-order guess of a strike from the state alone
   (``g > 0`` now and ``g - dt (dq_1 + dq_2) <= 0``, the guard of ``guard_feature``);
   and prints each one's noise standard deviation per target;
3. walks ``--starts`` starts from ``p(x_0)`` with the checkpoint's policy and compares
   the strikes that :class:`~torchpilco.models.events.EventGPDynamicsModel` decides
   from each state and torque (the guard at the no-strike prediction) with the strikes
   that happened: hits, misses and false alarms.

Usage::

    python benchmarks/compass_gait_strike_input.py --run runs/cg --json strike.json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from typing import Any

import numpy as np
import torch

from torchpilco._io import write_json
from torchpilco.experiments import compass_gait as cg
from torchpilco.models.events import EventGPDynamicsModel, insert_event
from torchpilco.models.gp_dynamics import GPDynamicsModel
from torchpilco.pilco import CHECKPOINT_FILE, Episode

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compass_gait_checkpoint import load_config  # noqa: E402


def label_strikes(env, episode: Episode) -> tuple[torch.Tensor, float]:
    """The strikes in each control period of ``episode``, by simulating it again.

    Args:
        env: the run's walker (:func:`~torchpilco.experiments.compass_gait.make_env`).
        episode: states `(T+1) x D` (the first four: the walker's angles and rates) and
            torques `T x 1`.

    Returns:
        ``(events, worst)``: `T` indicators (1. where the period held a strike) and the
        largest difference between a simulated next state and the recorded one (the
        labels are those of the run's walker only if it is at round-off).
    """
    S, U = episode.states.numpy(), episode.actions.numpy()
    events, worst = [], 0.0
    for t in range(len(U)):
        best: tuple[float, int] | None = None
        for stance in ("left", "right"):
            env.reset(options={"state": S[t, :4], "stance": stance})
            obs, *_, info = env.step(U[t])
            err = float(np.abs(obs[:4] - S[t + 1, :4]).max())
            if best is None or err < best[0]:
                best = (err, int(info["impacts"]))
        assert best is not None
        worst = max(worst, best[0])
        events.append(float(best[1] > 0))
    return torch.tensor(events, dtype=episode.states.dtype), worst


def noise_std(learner, events: torch.Tensor | None, fit_iter: int) -> list[float]:
    """The noise standard deviation per target of a GP fitted to the learner's data,
    over ``[z; u]`` (``events`` None) or ``[z; e; u]`` (``e`` one per row of the
    learner's dataset, its mirrored half included)."""
    X, Y = learner.dataset()
    P = learner.aug_dim
    feats = learner.features
    if events is not None:
        X = insert_event(X, events, P)
        if feats is not None:  # the event column joins every target's inputs
            feats = [[i if i < P else i + 1 for i in f] + [P] for f in feats]
    model = GPDynamicsModel(X, Y, features=feats, absolute_targets=learner.absolute_targets)
    model.fit(max_iter=fit_iter, progress=False)
    return model.noise_var.detach().sqrt().tolist()


def main(argv=None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, help="a compass-gait run's output directory")
    ap.add_argument("--checkpoint", default="", help=f"default: RUN/{CHECKPOINT_FILE}")
    ap.add_argument("--starts", type=int, default=40, help="walks for the strike decisions")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each walk")
    ap.add_argument("--seed-base", type=int, default=1000)
    ap.add_argument("--fit-iter", type=int, default=60, help="L-BFGS steps of each GP fit")
    ap.add_argument("--write-events", default="", help="save the labelled checkpoint here")
    ap.add_argument("--json", default="", help="write the numbers here")
    args = ap.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    run_cfg = load_config(args.run, {})
    ck = args.checkpoint or os.path.join(args.run, CHECKPOINT_FILE)
    state = torch.load(ck, weights_only=True)
    # 1. the strikes of every recorded transition
    base = dataclasses.replace(run_cfg, strike_input=False)
    if base.propagator == "moment_matching":  # (the learners here only hold data and fit)
        base = dataclasses.replace(base, propagator="linearization")
    cfg = base.effective()
    env = cg.make_env(cfg)
    worst, n_strikes = 0.0, 0
    for e in state["episodes"]:
        ev, w = label_strikes(env, Episode(**e))
        e["events"] = ev
        worst, n_strikes = max(worst, w), n_strikes + int(ev.sum())
    n = sum(len(e["actions"]) for e in state["episodes"])
    if args.write_events:
        torch.save(state, args.write_events)
    # 2. the GP's noise without, with and with a guessed strike input
    plain = cg.make_learner(base)
    plain.episodes = [Episode(**e) for e in state["episodes"]]
    X, _ = plain.dataset()
    mirrored = X.shape[0] // n  # 2 with the mirrored copies
    labels = torch.cat([torch.as_tensor(e["events"]) for e in state["episodes"]] * mirrored)
    # the guard now and its first-order guess at the period's end (guard_feature's)
    x = X[:, :4]
    g_now = cg.StrikeGuard(env.params.gamma)(x)
    g_end = cg.guard_augmentation(env.params.gamma, cfg.dt).points(x)[:, 4]
    guess = ((g_now > 0) & (g_end <= 0)).to(X.dtype)
    noise = {
        "without the strike": noise_std(plain, None, args.fit_iter),
        "with the strike": noise_std(plain, labels, args.fit_iter),
        "with the first-order guess": noise_std(plain, guess, args.fit_iter),
    }
    # 3. the strikes the event model decides on fresh walks of the checkpoint's policy
    learner = cg.make_learner(dataclasses.replace(base, strike_input=True))
    learner.episodes = plain.episodes
    learner.policy.load_state_dict(state["policy"])
    learner.fit_model()
    model = learner.model
    assert isinstance(model, EventGPDynamicsModel)
    hits = misses = false_alarms = periods = 0
    for i in range(args.starts):
        w = cg.walk(env, learner._policy_action, args.seconds, seed=args.seed_base + i)
        T = len(w["actions"])
        steps = np.asarray(w["steps"])
        true = torch.as_tensor(np.diff(steps[: T + 1]) > 0)
        z = torch.as_tensor(w["states"][:T], dtype=torch.float64)
        zu = torch.cat([learner.augment.points(z) if learner.augment else z,
                        torch.as_tensor(np.asarray(w["actions"]).reshape(T, -1))], -1)  # fmt: skip
        decided = model.events(zu).bool()
        hits += int((decided & true).sum())
        misses += int((~decided & true).sum())
        false_alarms += int((decided & ~true).sum())
        periods += T
    env.close()
    row = {
        "checkpoint": ck,
        "transitions": n,
        "strikes": n_strikes,
        "worst_match": worst,
        "noise_std": noise,
        "event_model_noise_std": model.noise_var.detach().sqrt().tolist(),
        "decisions": {
            "periods": periods,
            "strikes": hits + misses,
            "hits": hits,
            "misses": misses,
            "false_alarms": false_alarms,
        },
    }
    print(
        f"{ck}: {n} transitions, {n_strikes} with a strike (re-simulated to {worst:.1e})\n"
        "  GP noise std per target:"
    )
    for name, v in noise.items():
        print(f"    {name:28s} " + " ".join(f"{s:.4f}" for s in v))
    d = row["decisions"]
    print(
        f"  strikes decided on {args.starts} walks ({d['periods']} periods, {d['strikes']} "
        f"strikes): {d['hits']} hits, {d['misses']} misses, {d['false_alarms']} false alarms"
    )
    if args.json:
        write_json(args.json, row)
    return row


if __name__ == "__main__":
    main()
