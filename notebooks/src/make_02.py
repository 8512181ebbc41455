"""Writes notebooks/02_walkers.ipynb (run from the repository root; outputs are not stored)."""

import nbformat as nbf

md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
cells = [
    md(
        "# The walkers: compass gait and spring-legged biped\n\n"
        "`walkers` holds the two systems of the paper as Gymnasium environments (it does "
        "not import `torchpilco`):\n\n"
        "- `CompassGaitEnv`: Byl & Tedrake's compass gait walker, exact swing dynamics, "
        "heel strikes located by the ODE solver, inelastic impacts;\n"
        "- `BipedEnv`: a MuJoCo planar 7-segment biped with passive, spring-loaded knees "
        "and ankles and two hip torques, in the spirit of the JenaWalker II.\n\n"
        "This tutorial shows the compass gait walking passively down a slope, the biped "
        "going from standing to running, and writes both as Rerun recordings next to the "
        "notebook (`rerun walkers.rrd` opens them). `TORCHPILCO_SMOKE_TEST=1` shortens it."
    ),
    code(
        "import os\n\n"
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "import rerun as rr\n\n"
        "from walkers import CompassGaitEnv, CompassGaitParams\n"
        "from walkers.compass_gait import collect_rollout, find_passive_fixed_point\n"
        "from walkers.rendering import log_compass_gait_rollout, render_strip\n\n"
        "SMOKE_TEST = os.environ.get('TORCHPILCO_SMOKE_TEST') == '1'"
    ),
    md(
        "## Passive walking downhill\n\n"
        "On a 0.0525 rad downhill slope the unactuated walker has a stable period-one gait. "
        "Newton's method on the Poincare map refines its post-impact state (math.md Sec. 8 "
        "gives it to four digits); started there, the walker keeps walking with zero torque."
    ),
    code(
        "params = CompassGaitParams(gamma=0.0525)\n"
        "fp = find_passive_fixed_point(params)\n"
        "print('post-impact state [th_st, th_sw, dth_st, dth_sw]:', np.round(fp.state, 6))\n"
        "print(f'step period {fp.period:.4f} s, step length {fp.step_length:.4f} m')\n"
        "env = CompassGaitEnv(params=params, coordinates='stance_swing')\n"
        "steps = 40 if SMOKE_TEST else 120\n"
        "roll = collect_rollout(env, None, steps=steps, options={'state': fp.state, 'stance': 'left'})\n"
        "print('heel strikes:', roll['steps'][-1], ' fell:', roll['terminated'])"
    ),
    code(
        "idx = np.linspace(0, len(roll['times']) - 1, 6).astype(int)\n"
        "strip = render_strip(roll, params, idx, width=240, height=200)\n"
        "plt.figure(figsize=(12, 2.5))\n"
        "plt.imshow(strip)\n"
        "plt.axis('off')\n"
        "plt.title('passive gait down a 0.0525 rad slope (left leg blue, right leg red)')\n"
        "plt.show()"
    ),
    md("The same rollout as a Rerun recording: legs, hip and the state over time."),
    code(
        "rec = rr.RecordingStream('torchpilco_walkers')\n"
        "rec.save('walkers.rrd')\n"
        "log_compass_gait_rollout(rec, roll['states'], roll['stance'], roll['times'],\n"
        "                         params=params, coordinates='stance_swing',\n"
        "                         stance_foot_s=roll['stance_foot_s'], actions=roll['actions'])"
    ),
    md(
        "## The biped: from standing into running\n\n"
        "`generate_dataset` runs the 7.5 s standing-to-running series at the simulation "
        "rate (3240 Hz) under a hip oscillator and returns the 23-D observations (speed, "
        "body and joint positions), the torques and the 60 Hz pairs used for model learning."
    ),
    code(
        "import walkers.biped as wb\n\n"
        "duration = 7.5  # about a second of simulation\n"
        "data = wb.generate_dataset(seed=0, duration=duration)\n"
        "print(wb.gait_metrics(data))\n"
        "fig, ax = plt.subplots(figsize=(8, 2.5))\n"
        "ax.plot(data['time'], data['states'][:, 0])\n"
        "ax.set_xlabel('time (s)')\n"
        "ax.set_ylabel('forward speed (m/s)')\n"
        "plt.show()"
    ),
    code(
        "fig, ax = plt.subplots(figsize=(12, 3))\n"
        "for k in np.linspace(0, len(data['time']) - 1, 12).astype(int):\n"
        "    wb.draw_observation(data['states'][k], ax=ax, alpha=0.8)\n"
        "ax.set_aspect('equal')\n"
        "ax.set_title('stick figures every ~0.7 s, standing (left) to running (right)')\n"
        "plt.show()\n"
        "wb.log_to_rerun(data, rec)\n"
        "rec.flush()\n"
        "print('wrote walkers.rrd:', os.path.getsize('walkers.rrd'), 'bytes')"
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
nbf.write(nb, "notebooks/02_walkers.ipynb")
