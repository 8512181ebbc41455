"""Writes notebooks/05_biped_model_and_sis.ipynb (run once; outputs are not stored)."""

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# A 23-D locomotion model of a biped, and Sure Independence Screening\n\n"
        "This tutorial follows Sec. III-B of *Toward Fast Policy Search for Learning Legged "
        "Locomotion* (Figs. 7, 8 and 9) on the MuJoCo biped of `walkers.biped`:\n\n"
        "1. simulate the biped from standing into a running gait (7.5 s) and cut the series "
        "into 60 Hz pairs `(x_t, u_t) -> x_{t+1/60}`;\n"
        "2. learn a GP model `R^25 -> R^23` from 450 random pairs and check its one-step "
        "predictions (NLL, RMSE, coverage of the 95% band);\n"
        "3. screen the inputs by their correlation with the targets (SIS) and give each "
        "target's GP only its `d` best state inputs (plus the two hip torques);\n"
        "4. propagate a Gaussian through the reduced model with moment matching;\n"
        "5. run the whole study (the command line's `torchpilco biped-model`).\n\n"
        "Set `TORCHPILCO_SMOKE_TEST=1` to run everything on a shorter series and fewer points "
        "(the tests do)."
    ),
    nbf.v4.new_code_cell(
        "import os\n\n"
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "import torch\n\n"
        "import torchpilco as tp\n"
        "from torchpilco.experiments.biped_model import (\n"
        "    BipedModelConfig,\n"
        "    evaluate_predictions,\n"
        "    run,\n"
        "    timing_gaussian,\n"
        ")\n"
        "from torchpilco.features.sis import sure_independence_screening\n\n"
        "SMOKE_TEST = os.environ.get('TORCHPILCO_SMOKE_TEST') == '1'\n"
        "torch.set_default_dtype(torch.float64)\n"
        "if SMOKE_TEST:\n"
        "    torch.set_num_threads(1)  # small matrices: one thread is fastest"
    ),
    nbf.v4.new_markdown_cell(
        "## The data\n\n"
        "`generate_dataset` simulates the biped at 3240 Hz and pairs every physics step with "
        "the one 1/60 s later. The state has 23 dimensions: the forward speed, the body's "
        "(x, y) and the (x, y) of hip, knee, ankle, heel and ball of each leg; the controls "
        "are the two hip torques."
    ),
    nbf.v4.new_code_cell(
        "from walkers.biped import generate_dataset\n\n"
        "data = generate_dataset(seed=0, duration=3.0 if SMOKE_TEST else 7.5)\n"
        "names = [str(n) for n in data['state_names']]\n"
        "X_all = torch.as_tensor(data['inputs'])                # [x_t, u_t]\n"
        "dY_all = torch.as_tensor(data['target_differences'])  # x_{t+1/60} - x_t\n"
        "print(X_all.shape, dY_all.shape)\n"
        "plt.figure(figsize=(8, 2.5))\n"
        "plt.plot(data['time'], data['states'][:, 0])\n"
        "plt.xlabel('time (s)')\n"
        "plt.ylabel('speed (m/s)');"
    ),
    nbf.v4.new_markdown_cell(
        "## A GP model from 450 random pairs (Fig. 7)\n\n"
        "PILCO models the differences `Delta = x_{t+1} - x_t`; the prediction of the next "
        "state is `x_t + Delta`. The test inputs are equally spaced in time. The NLL is that "
        "of the 23-D Gaussian with the per-target predictive variances (noise included)."
    ),
    nbf.v4.new_code_cell(
        "n = 60 if SMOKE_TEST else 450\n"
        "rng = np.random.default_rng(0)\n"
        "train = np.sort(rng.choice(len(X_all), size=n, replace=False))\n"
        "test = np.linspace(0, len(X_all) - 1, 100 if SMOKE_TEST else 1000).round().astype(int)\n"
        "X, dY = X_all[train], dY_all[train]\n\n"
        "model = tp.GPDynamicsModel(X, dY)\n"
        "model.fit(max_iter=20)\n"
        "mean, var = model.posterior(X_all[test])\n"
        "var = var + model.noise_var  # the observed targets are noisy\n"
        "full = evaluate_predictions(mean, var, dY_all[test])\n"
        "print(f\"NLL per test point {full['nll']:.2f}, 95% band coverage {full['coverage']:.3f}\")\n"
        "print('speed RMSE', round(full['rmse'][0], 4), 'm/s')"
    ),
    nbf.v4.new_code_cell(
        "t = data['input_time'][test]\n"
        "speed_now = X_all[test, 0].numpy()\n"
        "m = speed_now + mean[:, 0].detach().numpy()\n"
        "s = var[:, 0].sqrt().detach().numpy()\n"
        "plt.figure(figsize=(8, 3))\n"
        "plt.fill_between(t, m - 1.96 * s, m + 1.96 * s, alpha=0.4, label='95% band')\n"
        "plt.plot(t, speed_now + dY_all[test, 0].numpy(), 'r', lw=0.8, label='ground truth')\n"
        "plt.xlabel('time (s)')\n"
        "plt.ylabel('speed 1/60 s later')\n"
        "plt.legend();"
    ),
    nbf.v4.new_markdown_cell(
        "## Sure Independence Screening (Fig. 8)\n\n"
        "`sure_independence_screening` correlates every input column with every target "
        "column (one matrix product, so it scales to thousands of dimensions) and keeps, per "
        "target, the `d` state inputs with the largest absolute correlation; the controls are "
        "always kept. Its `notes` report constant columns and ties (the body and hip "
        "coordinates of this biped coincide, so some correlations tie exactly)."
    ),
    nbf.v4.new_code_cell(
        "d = 3 if SMOKE_TEST else 8\n"
        "sis = sure_independence_screening(X, dY, d, num_controls=2)\n"
        "in_names = [str(n) for n in data['input_names']]\n"
        "for e in (0, 1, 5):\n"
        "    print(f'{names[e]:>12}:', [in_names[j] for j in sis.indices[e].tolist()])\n"
        "print('state inputs some target uses:', len(sis.selected_state_union()))\n"
        "print(*sis.notes, sep='\\n')\n"
        "plt.figure(figsize=(6, 6))\n"
        "plt.imshow(sis.correlation, cmap='gray', vmin=-1, vmax=1)\n"
        "plt.yticks(range(25), in_names, fontsize=6)\n"
        "plt.xticks(range(23), names, rotation=90, fontsize=6)\n"
        "plt.colorbar(shrink=0.7);"
    ),
    nbf.v4.new_markdown_cell(
        "## The reduced model\n\n"
        "`sis.features()` is the `features=` argument of `GPDynamicsModel`: each target's GP "
        "sees only its inputs (the others get a zero inverse length-scale), and the model "
        "still predicts all 23 targets."
    ),
    nbf.v4.new_code_cell(
        "reduced = tp.GPDynamicsModel(X, dY, features=sis.features())\n"
        "reduced.fit(max_iter=20)\n"
        "mr, vr = reduced.posterior(X_all[test])\n"
        "red = evaluate_predictions(mr, vr + reduced.noise_var, dY_all[test])\n"
        "print(f\"d = {d}: NLL {red['nll']:.2f} (full {full['nll']:.2f}), relative \"\n"
        "      f\"{full['nll'] - red['nll']:.2f}, coverage {red['coverage']:.3f}\")"
    ),
    nbf.v4.new_markdown_cell(
        "## Moment matching through the reduced model\n\n"
        "The reduced model plugs into the propagators unchanged: a step from a Gaussian "
        "state (std a tenth of the data's per dimension), and policy gradients through it."
    ),
    nbf.v4.new_code_cell(
        "policy = tp.RBFPolicy(23, 2, 10, max_action=10.0)\n"
        "sd = X[:, :23].std(0)\n"
        "policy.init_from_states(X[:, :23], lengthscales=sd)\n"
        "x0 = timing_gaussian(X_all[test[len(test) // 2], :23], sd, 0.1)\n"
        "x1 = tp.MomentMatching().step(reduced, policy, x0)\n"
        "print('predicted speed 1/60 s later:', round(x1.mean[0].item(), 3), '+-',\n"
        "      round(x1.cov[0, 0].sqrt().item(), 3))\n"
        "(x1.mean.sum() + x1.cov.trace()).backward()  # policy gradients through the step\n"
        "print('gradient norm of the policy weights:', policy.weights.grad.norm().item())"
    ),
    nbf.v4.new_markdown_cell(
        "## The whole study (Figs. 7, 8, 9)\n\n"
        "`run(BipedModelConfig(...))` is what `torchpilco biped-model` runs: the full model, "
        "SIS-reduced models for each `d`, the time of one step of moment matching plus policy "
        "gradients, the figures, a table and a Rerun recording (`rerun biped_model.rrd`). "
        "All 23 values of `d` take about half an hour on two busy cores; this notebook uses a "
        "few."
    ),
    nbf.v4.new_code_cell(
        "cfg = BipedModelConfig(\n"
        "    out='biped_model_run',\n"
        "    smoke=SMOKE_TEST,\n"
        "    d_values=() if SMOKE_TEST else (1, 2, 4, 8, 16, 23),\n"
        "    progress=False,\n"
        ")\n"
        "result = run(cfg)\n"
        "for r in result.summary['sis']:\n"
        "    print(f\"d = {r['d']:2d}: relative NLL {r['relative_nll']:8.2f}, \"\n"
        "          f\"step {r['step_seconds']:.3f} s (|U| = {r['union']})\")\n"
        "print('flat from d =', result.summary['flattening']['d_flat'])"
    ),
    nbf.v4.new_code_cell(
        "from IPython.display import Image, display\n\n"
        "for key in ('fig7_speed', 'fig8', 'fig9'):\n"
        "    display(Image(filename=result.files[key]))"
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/05_biped_model_and_sis.ipynb")
