"""Writes notebooks/04_compass_gait_uphill.ipynb (run from the repository root; no outputs stored)."""

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# PILCO walks the compass gait walker up a 1 degree slope\n\n"
        "The headline experiment of *Toward Fast Policy Search for Learning Legged Locomotion* "
        "(Sec. III-A, Figs. 4 and 5), step by step: the walker, the initial state, the cost "
        "with its exact expectation, the learner, a run, and what it wrote. The same run is "
        "`torchpilco compass-gait` on the command line; `docs/compass_gait_experiment.md` has "
        "the measured numbers.\n\n"
        "Set `TORCHPILCO_SMOKE_TEST=1` to run everything tiny, in a minute or two (the tests "
        "do); without it the last part runs the full experiment with the settings that walk "
        "(under a minute on two cores)."
    ),
    nbf.v4.new_code_cell(
        "import os\n"
        "import tempfile\n\n"
        "import numpy as np\n"
        "import torch\n"
        "from IPython.display import Image, display\n\n"
        "from torchpilco.distributions import Gaussian\n"
        "from torchpilco.experiments import compass_gait as cg\n\n"
        "SMOKE_TEST = os.environ.get('TORCHPILCO_SMOKE_TEST') == '1'\n"
        "torch.set_default_dtype(torch.float64)\n"
        "torch.set_num_threads(1)  # many small tensor operations: one thread is fastest\n"
        "OUT = tempfile.mkdtemp(prefix='compass_gait_')"
    ),
    nbf.v4.new_markdown_cell(
        "## The walker and the initial state\n\n"
        "Two 1 m legs of 5 kg, a 10 kg hip, a hip torque in [-20, 20] N m, a 1 degree uphill "
        "slope (`walkers.compass_gait.CompassGaitEnv`). The paper's initial mean "
        "`[-0.36, 0.23, 0, -0.8]` (stance foot ahead of the hip, hip at rest) makes the walker "
        "fall backwards whatever the torque: the stance leg's angular acceleration is negative "
        "for every admissible torque. The experiment keeps the paper's leg angles, swing "
        "rate and covariance `1e-4 I`, and gives the stance leg the forward rate 1.5 rad/s "
        "of a walker just after a heel strike."
    ),
    nbf.v4.new_code_cell(
        "from walkers.compass_gait import CompassGaitParams, swing_dynamics\n\n"
        "acc = [swing_dynamics(np.array(cg.PAPER_INITIAL_MEAN), u, CompassGaitParams())[2]\n"
        "       for u in (-20.0, 0.0, 20.0)]\n"
        "print('paper mean: stance-leg acceleration for u = -20, 0, 20 N m:', np.round(acc, 2))\n"
        "print('our initial mean:', cg.INITIAL_MEAN)"
    ),
    nbf.v4.new_markdown_cell(
        "Before learning anything: is the uphill walk possible from there? A hand-made "
        "feedback law (`cg.reference_controller`: push the swing leg forward early in the "
        "stance, then hold it 0.41 rad ahead) walks from most starts drawn from `p(x_0)`."
    ),
    nbf.v4.new_code_cell(
        "config = cg.CompassGaitConfig(out=OUT, progress=False, smoke=SMOKE_TEST)\n"
        "ref = cg.evaluate_policy(None, config, swing_torque=cg.reference_controller)\n"
        "print(f\"reference controller: {ref['successes']}/{len(ref['success'])} successful starts; \"\n"
        "      f\"distance {np.round(ref['distance'], 2)} m, steps {ref['steps']}\")\n"
        "img, walk = cg.gait_strip(None, config, os.path.join(OUT, 'reference.png'),\n"
        "                          swing_torque=cg.reference_controller, frames=6)\n"
        "display(Image(filename=os.path.join(OUT, 'reference.png')))"
    ),
    nbf.v4.new_markdown_cell(
        "## The cost and its exact expectation\n\n"
        "In the paper's left/right coordinates the stance leg is not in the state, so the "
        "cost asks that *some* leg be near vertical (the hip's height) and near vertical "
        "while moving forward at the target speed (the hip's velocity), with the product "
        "`(1 - e(q_l)) (1 - e(q_r))` as a soft 'or'. Every term is a saturating cost of the "
        "Gaussian state, so `E[c]` and `var[c]` are exact; here they are checked against a "
        "Monte Carlo estimate."
    ),
    nbf.v4.new_code_cell(
        "cost = cg.make_cost(config)\n"
        "x = Gaussian(torch.tensor([-0.1, 0.2, 0.8, -1.0]), torch.diag(torch.tensor([0.02, 0.03, 0.3, 0.4])))\n"
        "exact = cost.expected(x)\n"
        "n = 20_000 if SMOKE_TEST else 400_000\n"
        "c = cost(x.sample(n, generator=torch.Generator().manual_seed(0)))\n"
        "print(f'E[c] exact {exact.mean.item():.5f}, Monte Carlo {c.mean().item():.5f} '\n"
        "      f'+- {2 * c.std().item() / n**0.5:.5f}')\n"
        "print(f'var[c] exact {exact.var.item():.5f}, Monte Carlo {c.var().item():.5f}')"
    ),
    nbf.v4.new_markdown_cell(
        "## The learner\n\n"
        "A GP from `(x_t, u_t)` in R^5 to `x_{t+1} - x_t` in R^4, random-torque initial data, "
        "and an RBF policy with 50 bases bounded to 20 N m, its parameters drawn from a "
        "standard normal. With `policy='mirror_rbf'` the policy is the same controller for "
        "either stance leg (50 learned bases and their mirror images)."
    ),
    nbf.v4.new_code_cell(
        "learner = cg.make_learner(config)\n"
        "print(type(learner).__name__, type(learner.policy).__name__,\n"
        "      'policy parameters:', learner.policy.num_parameters, ' horizon:', learner.horizon)"
    ),
    nbf.v4.new_markdown_cell(
        "## A run\n\n"
        "`cg.run(config)` learns until the success test passes (from 10 starts drawn from "
        "`p(x_0)`, 10 s of walking each: no fall, at least 10 steps and 3 m up the slope, in at "
        "least 9 of the 10) or the iterations run out. It writes the checkpoint, "
        "`learning_curve.png` (Fig. 5), `gait.png` and the Rerun recording `run.rrd`.\n\n"
        "The run below uses the settings that learn the walk (`--preset walk` on the command "
        "line): the paper's loop, plus the push-off of the paper's reference walker at "
        "5 N s, the hip's speed as a fifth state with a cost on it, a horizon that grows "
        "from 2 s to 10 s, trials 2 s past it, a start ten times as wide in the objective, "
        "and a bonus on the cost's spread. With seed 3 it learns the walk in three "
        "iterations, from 7 s of data (under a minute on two cores; it does so in 6 of "
        "10 seeds, see the docs)."
    ),
    nbf.v4.new_code_cell(
        "walk = cg.CompassGaitConfig.from_preset(\n"
        "    'walk', seed=3, out=os.path.join(OUT, 'walk'), progress=False, smoke=SMOKE_TEST\n"
        ")\n"
        "print({k: getattr(walk, k) for k in cg.WALK_PRESET})"
    ),
    nbf.v4.new_code_cell(
        "result = cg.run(walk)\n"
        "s = result.summary\n"
        "print('solved:', s['solved'], ' at', s['solved_at_seconds'], 's of data;',\n"
        "      'iterations:', s['iterations'], ' data:', round(s['data_seconds'], 1), 's')\n"
        "for r in result.records:\n"
        "    t = r['test']\n"
        "    print(f\"iteration {r['iteration']}: {r['data_seconds']:.1f} s of data, \"\n"
        "          f\"{t['successes']}/{len(t['success'])} successes, mean distance \"\n"
        "          f\"{np.mean(t['distance']):.2f} m, cost {t['trajectory_cost']:.3f}\")\n"
        "display(Image(filename=os.path.join(walk.out, 'learning_curve.png')))\n"
        "display(Image(filename=os.path.join(walk.out, 'gait.png')))\n"
        "print(sorted(os.listdir(walk.out)))"
    ),
    nbf.v4.new_markdown_cell(
        "`rerun run.rrd` shows, for every iteration, the walker's trial (`iterations/<k>/walker`) "
        "and the predicted state distribution against the trajectory that happened "
        "(`iterations/<k>/state`). `torchpilco compass-gait --seeds 0-9` runs a study of many "
        "seeds in parallel (`--backend ray` on a Ray cluster) and draws Fig. 5 over them."
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/04_compass_gait_uphill.ipynb")
