"""A simulated two-robot cell calibrated with AXB=YCZ, against the classic 2-step.

Robot 1 carries a sensor (e.g. a tracker camera), robot 2 carries a marker. The sensor reads the
marker pose ``B_i = T_sensor_marker``; the robots report ``A_i = T_base1_flange1`` and
``C_i = T_base2_flange2``. Unknown: ``X = T_flange1_sensor``, ``Y = T_base1_base2`` and
``Z = T_flange2_marker``, with ``A_i X B_i = Y C_i Z``.

The recording: 20 measurements with both robots moving, 10 with robot 1 held still and 10 with
robot 2 held still. The 2-step baseline solves the two held-still groups as separate AX=YB problems
and chains them into ``Y``; the joint solve uses every measurement at once.

Writes multi_robot_cell.png: the errors of X, Y and Z over the simulated cells, joint vs 2-step.

Run: ``.venv/bin/python examples/multi_robot_cell.py [--cells 200] [--plot multi_robot_cell.png]``
"""

from __future__ import annotations

import argparse
import os

# XLA's CPU runtime sometimes never finishes one of these vmapped solver programs (the main thread
# waits on its buffers, every worker idles: a lost wake-up; PyAutoFit#1528 reports the same). Both
# settings have to be made before JAX starts its CPU backend: single-threaded Eigen and synchronous
# CPU dispatch.
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()

import jax

jax.config.update("jax_cpu_enable_async_dispatch", False)  # see above

# The rest only after JAX's CPU settings above (hence E402).
import numpy as np  # noqa: E402

import jaxcal as jc  # noqa: E402
from jaxcal.lie import se3  # noqa: E402


def errors(r, cell):
    """Rotation (deg) and translation (mm) error of X, Y, Z."""
    out = {}
    for name, T, T_true in (("X", r.X, cell.X), ("Y", r.Y, cell.Y), ("Z", r.Z, cell.Z)):
        a, d = se3.distance(T, T_true)
        out[name] = (np.degrees(np.asarray(a)), np.asarray(d))
    return out


def one_sigma(r):
    """Per unknown: 1-sigma of the rotation (deg) and translation (mm) error norms."""
    var = np.asarray(r.std) ** 2
    return {
        n: (
            np.degrees(np.sqrt(var[6 * k : 6 * k + 3].sum())),
            np.sqrt(var[6 * k + 3 : 6 * k + 6].sum()),
        )
        for k, n in enumerate("XYZ")
    }


def plot(ej, et, path, n_cells):
    """Box plots of the per-cell rotation and translation errors of X, Y, Z: joint vs 2-step
    (PNG)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    for ax, (i, label) in zip(
        fig.subplots(1, 2),
        ((0, "rotation error (deg)"), (1, "translation error (mm)")),
        strict=False,
    ):
        data, pos, colors = [], [], []
        for k, n in enumerate("XYZ"):
            for j, (e, c) in enumerate(((ej, "tab:blue"), (et, "tab:orange"))):
                data.append(np.ravel(e[n][i]))
                pos.append(3 * k + j)
                colors.append(c)
        bp = ax.boxplot(data, positions=pos, widths=0.7, patch_artist=True, showfliers=False)
        for patch, c in zip(bp["boxes"], colors, strict=False):
            patch.set_facecolor(c)
        ax.set_xticks([3 * k + 0.5 for k in range(3)], list("XYZ"))
        ax.set_ylabel(label)
        ax.legend(bp["boxes"][:2], ["joint AXB=YCZ", "2-step (two AX=YB)"], fontsize=8)
    fig.suptitle(f"two-robot cell, {n_cells} simulated cells: errors per unknown")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument(
        "--cells", type=int, default=200, help="simulated cells for the error statistics"
    )
    ap.add_argument("--plot", default="multi_robot_cell.png", help="PNG of the errors per unknown")
    args = ap.parse_args()
    noise = dict(noise_rotation=np.radians(0.1), noise_translation=0.5)
    cell = jc.sim.multi_robot_cell(jax.random.PRNGKey(0), 20, n_fixed_a=10, n_fixed_c=10, **noise)
    print(
        f"two-robot cell: {cell.A.shape[0]} measurements, sensor noise 0.1 deg / 0.5 mm per axis\n"
    )

    joint = jc.solve_axbycz(cell.A, cell.B, cell.C, unit="mm")
    two = jc.solve_axbycz(cell.A, cell.B, cell.C, method="two_step", unit="mm")
    print(joint.summary())
    print()

    e_joint, e_two, s_joint, s_two = (
        errors(joint, cell),
        errors(two, cell),
        one_sigma(joint),
        one_sigma(two),
    )
    print("error and predicted 1-sigma (norm over the three axes)")
    print(f"{'':3} {'joint AXB=YCZ':>34} {'2-step (two AX=YB)':>34}")
    print(
        f"{'':3} {'rot deg':>8} {'(1-sig)':>8} {'trans mm':>8} {'(1-sig)':>8} "
        f"{'rot deg':>8} {'(1-sig)':>8} {'trans mm':>8} {'(1-sig)':>8}"
    )
    for n in "XYZ":
        (ja, jd), (ta, td) = e_joint[n], e_two[n]
        print(
            f"{n:3} {float(ja):8.4f} {s_joint[n][0]:8.4f} {float(jd):8.3f} {s_joint[n][1]:8.3f} "
            f"{float(ta):8.4f} {s_two[n][0]:8.4f} {float(td):8.3f} {s_two[n][1]:8.3f}"
        )
    print("(the 2-step 1-sigma is the joint model's linearisation at the 2-step estimate)\n")

    # The same comparison over many simulated cells, solved in one compiled call per method.
    cells = jc.sim.multi_robot_cell(
        jax.random.PRNGKey(1), 20, n_fixed_a=10, n_fixed_c=10, batch=(args.cells,), **noise
    )
    rj = jc.solve_axbycz(cells.A, cells.B, cells.C, unit="mm")
    rt = jc.solve_axbycz(cells.A, cells.B, cells.C, method="two_step", unit="mm")
    ej, et = errors(rj, cells), errors(rt, cells)
    print(
        f"over {args.cells} cells (all ok: joint {bool(np.all(rj.ok))}, 2-step "
        f"{bool(np.all(rt.ok))}), RMS error:"
    )
    print(f"{'':3} {'joint rot deg':>14} {'2-step rot deg':>15} {'joint mm':>10} {'2-step mm':>10}")
    for n in "XYZ":
        rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
        print(
            f"{n:3} {rms(ej[n][0]):14.4f} {rms(et[n][0]):15.4f} {rms(ej[n][1]):10.3f} "
            f"{rms(et[n][1]):10.3f}"
        )
    if args.plot:
        plot(ej, et, args.plot, args.cells)
        print(f"errors per unknown: {args.plot}")


if __name__ == "__main__":
    main()
