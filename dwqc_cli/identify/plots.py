"""Plots like thesis Figs 6.16-6.20 (bounds of a pair's impact coefficient over hour [10, 11])
and predicted-vs-EPANET validation traces. Written with matplotlib's Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_plots(directory: Path, results, hour: tuple[float, float] = (10.0, 11.0),
                max_pairs: int = 12) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dwqc_cli.identify.pipeline import pair_coefficients

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for r in results:
        m = r.model
        dt = m.control_step_s
        k0, k1 = int(hour[0] * 3600 / dt), int(hour[1] * 3600 / dt)
        ks = np.arange(k0, k1 + 1)
        pairs = sorted(r.fit.get("impact_coefficients", {}).items(),
                       key=lambda kv: -kv[1]["nominal_max"])[:max_pairs]
        for name, _ in pairs:
            b, n = name.split("->")
            fig, ax = plt.subplots(figsize=(6, 3.5))
            for which, lab in (("hi", "upper parameter bound"), ("nominal", "Chebyshev parameter"),
                               ("lo", "lower parameter bound")):
                ax.plot(ks * dt / 3600, pair_coefficients(m, b, n, which)[ks], label=lab)
            ax.set_xlabel("time [h]")
            ax.set_ylabel(f"impact coefficient {b} -> {n}")
            ax.set_title(f"state {m.state}")
            ax.legend(fontsize=7)
            p = directory / f"{m.state}_{b}_to_{n}_bounds.png"
            fig.tight_layout()
            fig.savefig(p, dpi=90)
            plt.close(fig)
            out.append(p)
        v = r.validation
        if v:
            t = np.arange(v["y_true"].shape[0]) * dt / 3600
            N = m.n_outputs
            fig, axes = plt.subplots(N, 1, figsize=(8, 1.3 * N), sharex=True)
            for i, ax in enumerate(np.atleast_1d(axes)):
                ax.fill_between(t, v["y_lo"][:, i], v["y_hi"][:, i], color="C0", alpha=0.25, lw=0)
                ax.plot(t, v["y_true"][:, i], "k", lw=0.7, label="EPANET")
                ax.plot(t, v["y"][:, i], "C1", lw=0.7, label="model")
                ax.set_ylabel(m.nodes[i], fontsize=7)
            np.atleast_1d(axes)[0].legend(fontsize=6, loc="upper right")
            np.atleast_1d(axes)[-1].set_xlabel("time [h]")
            p = directory / f"{m.state}_validation.png"
            fig.tight_layout()
            fig.savefig(p, dpi=80)
            plt.close(fig)
            out.append(p)
    return out
