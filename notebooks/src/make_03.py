"""Writes notebooks/03_pilco_cartpole.ipynb (run once; outputs are not stored)."""

from pathlib import Path

import nbformat as nbf

md = nbf.v4.new_markdown_cell
code = nbf.v4.new_code_cell

cells = [
    md(
        "# PILCO on the cart-pole swing-up\n\n"
        "PILCO (probabilistic inference for learning control) learns a feedback policy from "
        "very little interaction data. The loop of Fig. 2 of *Toward Fast Policy Search for "
        "Learning Legged Locomotion*:\n\n"
        "1. apply random actions once, to get a first data set;\n"
        "2. fit a GP dynamics model `x_{t+1} - x_t = f(x_t, u_t)` by evidence maximisation;\n"
        "3. predict the state distributions `p(x_1), ..., p(x_T)` under the policy by moment "
        "matching, and the expected long-term cost `J(theta) = sum_t E[c(x_t)]` (Eq. 1);\n"
        "4. optimise the policy parameters `theta` with the analytic gradient `dJ/dtheta` "
        "(L-BFGS);\n"
        "5. apply the policy to the system, add the new data, and go back to 2.\n\n"
        "Here the system is PILCO's classic benchmark: swing a pole up from hanging down and "
        "balance it, with the cart near the origin, using a force of at most 10 N.\n\n"
        "Set `TORCHPILCO_SMOKE_TEST=1` to run it with tiny settings in well under two "
        "minutes (the tests do); the full run takes a while on a laptop CPU."
    ),
    code(
        "import os\n\n"
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "import torch\n\n"
        "from torchpilco.experiments.cartpole import (\n"
        "    STATE_NAMES,\n"
        "    CartPoleConfig,\n"
        "    cartpole_drawing,\n"
        "    make_learner,\n"
        "    trial_success,\n"
        ")\n\n"
        "SMOKE_TEST = os.environ.get('TORCHPILCO_SMOKE_TEST') == '1'\n"
        "torch.set_default_dtype(torch.float64)\n"
        "torch.set_num_threads(1)  # many small operations: one thread is usually fastest"
    ),
    md(
        "## The task\n\n"
        "`walkers.cartpole.CartPoleSwingUpEnv` has PILCO's settings: cart and pole 0.5 kg, "
        "pole 0.5 m, cart friction 0.1 N s/m, g = 9.82 m/s², dt = 0.1 s, 4 s trials, initial "
        "state `N(0, 0.1² I)` hanging down, and measurement noise of std 0.01 on every "
        "observed coordinate. The state is `[x, dx, dtheta, theta]` with `theta = 0` hanging "
        "and `pi` upright; the action is the normalised force in `[-1, 1]`.\n\n"
        "`CartPoleConfig` collects the experiment's settings; `make_learner` builds the "
        "environment, the policy, the cost, the propagator and the `PILCO` learner from it."
    ),
    code(
        "if SMOKE_TEST:\n"
        "    config = CartPoleConfig(\n"
        "        iterations=1, horizon_seconds=1.0, initial_random_seconds=1.0, num_basis=5,\n"
        "        policy_iterations=3, policy_max_evals=5, fit_max_iter=20, progress=False,\n"
        "        out='runs/notebook_cartpole',\n"
        "    )\n"
        "else:\n"
        "    config = CartPoleConfig(iterations=5, out='runs/notebook_cartpole')\n"
        "learner = make_learner(config)\n"
        "print(learner.env.unwrapped)\n"
        "print(learner.policy)\n"
        "print('policy parameters:', learner.policy.num_parameters)"
    ),
    md(
        "### The pieces\n\n"
        "* **Angles.** The pole can turn over, so the raw angle is a poor input. The "
        "augmentation `z = [x, dx, dtheta, theta, sin theta, cos theta]` is moment matched "
        "exactly for a Gaussian state; the GP sees `[x, dx, dtheta, sin theta, cos theta, u]`.\n"
        "* **Policy.** An RBF network with 50 bases on `[x, dx, dtheta, sin theta, cos theta]` "
        "(50·5 centres, 50 pseudo-targets, 5 widths: 305 parameters), squashed by the sine "
        "saturation `u = u_max (9 sin u' + sin 3u') / 8`. As in MATLAB PILCO, the network is "
        "the mean of a GP through pseudo-data: the optimiser moves targets `t_i` (the "
        "network's value near centre `c_i`) and the weights are `(K + r I)^-1 t` "
        "(`RBFPolicy(..., parametrization='targets')`). Learning the weights directly gives "
        "the same function class but a much worse conditioned search: from the same first "
        "data, L-BFGS reached a predicted cost of 0.93 per step with weights and 0.82 with "
        "targets.\n"
        "* **Cost.** `1 - exp(-d² / (2 · 0.25²))`, with `d` the distance of the pole's tip "
        "from the upright position above the origin, a saturating cost of "
        "`[x, sin theta, cos theta]` whose expected value under a Gaussian is exact."
    ),
    md(
        "## Step by step: random data, the model, one policy search\n\n"
        "`learn` runs the whole loop, but its steps are public methods too."
    ),
    code(
        "learner.initial_data()  # one random-action rollout\n"
        "X, Y = learner.dataset()\n"
        "print('GP inputs', tuple(X.shape), 'targets', tuple(Y.shape))\n"
        "model = learner.fit_model()\n"
        "print(model)"
    ),
    code(
        "with torch.no_grad():\n"
        "    print('predicted cost per step before optimising:', learner.objective().item())\n"
        "summary = learner.optimize_policy()\n"
        "print({k: summary[k] for k in ('objective_before', 'objective_after', 'evaluations')})"
    ),
    md(
        "Before the policy is applied, its trajectory is predicted. The moment-matched "
        "prediction of the random-data model is uncertain: the bands are wide where the data "
        "are thin."
    ),
    code(
        "def plot_prediction(learner, record=None):\n"
        "    '''Predicted means with 2-sigma bands (and the trial that happened, if any).'''\n"
        "    if record is None:\n"
        "        with torch.no_grad():\n"
        "            states, _, _ = learner.predict()\n"
        "        mean = torch.stack([s.mean for s in states]).numpy()\n"
        "        std = torch.stack([s.var.sqrt() for s in states]).numpy()\n"
        "        actual = None\n"
        "    else:\n"
        "        mean = np.asarray(record['pred_state_mean'])\n"
        "        std = np.asarray(record['pred_state_std'])\n"
        "        actual = np.asarray(record['actual_states'])\n"
        "    t = learner.dt * np.arange(mean.shape[0])\n"
        "    fig, axes = plt.subplots(1, 4, figsize=(14, 2.8))\n"
        "    for d, ax in enumerate(axes):\n"
        "        ax.fill_between(t, mean[:, d] - 2 * std[:, d], mean[:, d] + 2 * std[:, d], alpha=0.3)\n"
        "        ax.plot(t, mean[:, d], label='predicted')\n"
        "        if actual is not None:\n"
        "            ax.plot(t[: len(actual)], actual[:, d], 'k.-', label='actual')\n"
        "        ax.set_title(STATE_NAMES[d])\n"
        "        ax.set_xlabel('time (s)')\n"
        "    axes[0].legend()\n"
        "    fig.tight_layout()\n\n\n"
        "plot_prediction(learner)"
    ),
    md(
        "## The loop\n\n"
        "`learn(iterations)` runs fit, optimise, predict, apply and record until `iterations` "
        "trials are done (the step above is not one of them: its policy is optimised again "
        "from where it stopped). It writes a checkpoint after every iteration into "
        "`config.out` (resume an interrupted run with `learn(..., resume=True)` or "
        "`torchpilco cartpole --resume`) and a Rerun recording (`rerun run.rrd`) with every "
        "iteration's predictions against reality and its cost curves."
    ),
    code(
        "records = learner.learn(\n"
        "    config.iterations,\n"
        "    checkpoint_dir=config.out,\n"
        "    recording=os.path.join(config.out, 'run.rrd'),\n"
        "    state_names=STATE_NAMES,\n"
        ")\n"
        "for r in records:\n"
        "    states = np.asarray(r['true_states'] or r['actual_states'])\n"
        "    print(\n"
        "        f\"iteration {r['iteration']}: {r['data_seconds']:.0f} s of data, predicted \"\n"
        "        f\"{r['predicted_cost']:.3f}, incurred {r['incurred_cost']:.3f}, \"\n"
        '        f"swung up and balanced: {trial_success(states)}"\n'
        "    )"
    ),
    md(
        "## The learning curve\n\n"
        "As in the paper's Fig. 5: the expected cost per time step predicted before each trial "
        "and the cost the trial actually incurred, against the seconds of data the model was "
        "trained on."
    ),
    code(
        "curve = learner.learning_curve()\n"
        "fig, ax = plt.subplots(figsize=(5, 3.2))\n"
        "ax.plot(curve['data_seconds'], curve['predicted'], 'o--', label='predicted')\n"
        "ax.plot(curve['data_seconds'], curve['incurred'], 's-', label='incurred')\n"
        "ax.set_xlabel('seconds of data')\n"
        "ax.set_ylabel('cost per time step')\n"
        "ax.set_ylim(0, 1.05)\n"
        "ax.legend()\n"
        "fig.tight_layout()"
    ),
    md("## Prediction against reality in the last trial"),
    code("plot_prediction(learner, records[-1])"),
    md(
        "## Pictures of the swing-up\n\n"
        "The last trial's true states, drawn every few steps: cart (box), pole (line), tip "
        "(dot); later frames are darker."
    ),
    code(
        "r = records[-1]\n"
        "states = np.asarray(r['true_states'] or r['actual_states'])\n"
        "frames = range(0, len(states), max(1, len(states) // 10))\n"
        "fig, ax = plt.subplots(figsize=(9, 3))\n"
        "for i, k in enumerate(frames):\n"
        "    shade = 0.85 - 0.8 * i / max(1, len(frames) - 1)\n"
        "    cart, pole, rail = cartpole_drawing(states[k])\n"
        "    ax.plot(cart[:, 0], cart[:, 1], color=str(shade))\n"
        "    ax.plot(pole[:, 0], pole[:, 1], color=str(shade), lw=2)\n"
        "    ax.plot(pole[1, 0], pole[1, 1], 'o', color=str(shade), ms=4)\n"
        "ax.plot(rail[:, 0], rail[:, 1], 'k', lw=0.5)\n"
        "ax.plot(0, 0.5, 'r+', ms=12, label='target')\n"
        "ax.set_aspect('equal')\n"
        "ax.set_xlim(-1.5, 1.5)\n"
        "ax.legend()\n"
        "ax.set_title(f\"trial {r['iteration']}: t = 0 (light) to {learner.dt * (len(states) - 1):.1f} s (dark)\")\n"
        "fig.tight_layout()"
    ),
    md(
        "## From the command line\n\n"
        "The same experiment, with checkpoints and a recording:\n\n"
        "```\n"
        "torchpilco cartpole --seed 0 --iterations 5 --out runs/cartpole --threads 1\n"
        "torchpilco cartpole --out runs/cartpole --iterations 8 --resume    # four more s of data each\n"
        "torchpilco cartpole --propagator particles --set num_particles=400\n"
        "```\n\n"
        "`benchmarks/pilco_tasks.py` runs it over ten seeds for moment matching and particles."
    ),
]

for i, cell in enumerate(cells):
    cell.id = f"cell-{i:02d}"  # stable ids: regenerating gives the same file
nb = nbf.v4.new_notebook()
nb.cells = cells
nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
out = Path(__file__).resolve().parents[1] / "03_pilco_cartpole.ipynb"
nbf.write(nb, out)
print("wrote", out)

# the notebook's code cells follow `ruff format` (the style test checks notebooks too)
try:
    import subprocess

    subprocess.run(["ruff", "format", str(out)], check=False)
except FileNotFoundError:
    pass
