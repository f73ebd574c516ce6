"""The paper's figures (Jaquier, Ginsbourger & Calinon, CoRL 2019) as PNG files, headless.

    python examples/figures.py fig1|fig2|fig3|appendix|fig5a|all --out DIR [--quick]
                               [--data FILE] [--components auto|N] [--demos N] [--mogp-q Q]

- fig1.png: GMR vs MOGP (Q = 1 kernel, the paper's setting) on the B demonstrations (2-D view, each output over
  time, extrapolated to 2.5 s);
- fig2.png: GMR-based GP prior mean with 10 prior samples; posterior with 3 via-points and 3 posterior samples,
  extrapolated to 2.5 s (the paper's caption);
- fig3a.png … fig3e.png: the two-component 1-D example (no via-point; two via-points; three; lengthscales 0.1 and 5;
  noise 0.1);
- appendix_b.png: ProMP, KMP and the GMR-based GP with the same three via-points on the B;
  appendix_kmp_1d.png: KMP on the 1-D example with the paper's settings (Gaussian kernel, σ_l = 1);
  appendix_gmr_via.png: GMR with via-points step by step (jumps);
- fig5a.png: the peg-in-hole demonstrations over time with the GMM's C = 4 components (top) and GMR, MOGP and the
  GMR-based GP in the new situation, mean ± σ overlaid per output (bottom).

Every band is the mean ± 1 standard deviation. Data: ``gmrgp.make_letter_b`` with a fixed seed, or ``--data FILE``
(e.g. the 2-D letters' B.mat: the paper's Fig. 1–2 on the real letter, with the authors' via-points t = 0, 1, 1.9 s
at (−12.5, −11.5), (−0.5, −1.5), (−14.0, −7.5)). On other demonstrations the via-points are placed the same way
relative to them (examples/_letters.py: the demonstrations' mean plus the authors' offsets, scaled by the letter's
size).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import _common as common
import _letters
import matplotlib
from _cli import check_outputs, positive_int, save_figure

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

import gmrgp

DEMO = "0.75"
COLORS = {"GMR": "tab:blue", "MOGP": "tab:orange", "GMR-based GP": "tab:green", "ProMP": "tab:purple",
          "KMP": "tab:brown", "GMR (via-points step by step)": "tab:blue"}
EXTRAPOLATE = 1.25  # Fig. 1-2 predict up to 1.25 × the demonstrations' duration (2.5 s on the letters)
# the appendix's KMP on the 1-D example: the paper's Gaussian kernel with σ_l = 1; λ small so that the mean follows
# the GMR reference, λ_c so that the KMP variance is of the order of GMR's (N / λ_c scales it)
KMP_1D = {"lengthscale": 1.0, "lambda_mean": 0.1, "lambda_cov": 300.0, "n_ref": 100}
VIA = {"color": "red", "marker": "o", "s": 45, "zorder": 5, "edgecolor": "k", "linewidth": 0.6}


# ---------------------------------------------------------------------------------------------- plot helpers
def band(ax, t, mean, var, color, label=None, alpha=0.25, lw=2.0, ls="-"):
    sd = np.sqrt(np.clip(var, 0, None))
    ax.fill_between(t, mean - sd, mean + sd, color=color, alpha=alpha, lw=0)
    ax.plot(t, mean, color=color, lw=lw, ls=ls, label=label)


def plot_2d(ax, mean, cov, color, label=None, every=8, alpha=0.18):
    for i in range(0, mean.shape[0], every):
        e = common.ellipse(mean[i], cov[i])
        ax.fill(e[:, 0], e[:, 1], color=color, alpha=alpha, lw=0)
    ax.plot(mean[:, 0], mean[:, 1], color=color, lw=2, label=label)


def demos_2d(ax, demos):
    for d in demos:
        ax.plot(d[:, 0], d[:, 1], color=DEMO, lw=1)
    ax.set_xlabel("$y_1$")
    ax.set_ylabel("$y_2$")
    ax.set_aspect("equal", adjustable="datalim")


def demos_time(ax, t, demos, d):
    for demo in demos:
        ax.plot(t, demo[:, d], color=DEMO, lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(f"$y_{d + 1}$")


def trajectory_panels(axes, demos, t_demo, t, mean, cov, color, label, via=None, samples=None, prior_mean=None):
    """Row of three panels: 2-D view, y1(t), y2(t)."""
    demos_2d(axes[0], demos)
    plot_2d(axes[0], mean, cov, color, label)
    for d in range(2):
        demos_time(axes[d + 1], t_demo, demos, d)
        band(axes[d + 1], t, mean[:, d], cov[:, d, d], color, label)
    if prior_mean is not None:
        axes[0].plot(prior_mean[:, 0], prior_mean[:, 1], "k--", lw=1, label="prior mean")
        for d in range(2):
            axes[d + 1].plot(t, prior_mean[:, d], "k--", lw=1)
    if samples is not None:
        for s in samples:
            axes[0].plot(s[:, 0], s[:, 1], color=color, lw=0.8, alpha=0.8)
            for d in range(2):
                axes[d + 1].plot(t, s[:, d], color=color, lw=0.8, alpha=0.8)
    if via is not None:
        tv, yv = via
        axes[0].scatter(yv[:, 0], yv[:, 1], **VIA, label="via-points")
        for d in range(2):
            axes[d + 1].scatter(tv[:, 0], yv[:, d], **VIA)


def save(fig, out: Path, name: str) -> Path:
    path = out / name
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def shade_extrapolation(ax, t_last: float, t_end: float) -> None:
    ax.axvspan(t_last, t_end, color="0.92", zorder=0)
    ax.text(t_last + 0.02 * t_end, 0.9, "no data", fontsize=8, transform=ax.get_xaxis_transform())


def extrapolated_times(letter: _letters.Letter, n: int = 250) -> np.ndarray:
    """From the first sample to 1.25 × the last one (2.5 s on the letters), shape (n, 1)."""
    t = letter.t_demo
    return np.linspace(t[0], EXTRAPOLATE * t[-1], n)[:, None]


def via_label(letter: _letters.Letter) -> str:
    pts = "; ".join(f"t={t:g}: ({y[0]:.1f}, {y[1]:.1f})" for t, y in zip(letter.t_via[:, 0], letter.y_via))
    return f"via-points {pts}"


# ---------------------------------------------------------------------------------------------- figures
def fig1(out: Path, opts) -> list[Path]:
    """GMR vs MOGP: variability of the demonstrations vs uncertainty (growing where there is no data)."""
    letter = opts.letter
    demos, t_demo = letter.demos, letter.t_demo
    gmr = _letters.fit_gmr(letter)
    mogp = _letters.fit_mogp(letter, opts.mogp_q, opts.quick)
    t = extrapolated_times(letter)
    inside = t[:, 0] <= t_demo[-1]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    for row, (name, model) in enumerate((("GMR", gmr), (f"MOGP (Q = {opts.mogp_q})", mogp))):
        color = COLORS[name.split(" ")[0]]
        mean, cov = model.predict(t)
        demos_2d(axes[row, 0], demos)
        plot_2d(axes[row, 0], mean[inside], cov[inside], color, f"{name} (t ≤ {t_demo[-1]:g} s)")
        axes[row, 0].plot(mean[~inside, 0], mean[~inside, 1], color=color, lw=1.5, ls=":",
                          label=f"{name} (t > {t_demo[-1]:g} s)")
        axes[row, 0].legend(loc="lower right", fontsize=8)
        axes[row, 0].set_title(f"{name}: 2-D view")
        for d in range(2):
            ax = axes[row, d + 1]
            demos_time(ax, t_demo, demos, d)
            band(ax, t[:, 0], mean[:, d], cov[:, d, d], color, f"{name} mean ± σ")
            shade_extrapolation(ax, t_demo[-1], t[-1, 0])
            ax.set_xlim(-0.03 * t[-1, 0], t[-1, 0])
            ax.set_title(f"{name}: $y_{d + 1}(t)$")
            ax.legend(loc="lower left", fontsize=8)
    fig.suptitle(f"Fig. 1 — {letter.source}, C = {letter.n_components}: GMR encodes the variability of the "
                 "demonstrations;\nthe MOGP's variance is its uncertainty, small near the data and growing where "
                 "there is none")
    return [save(fig, out, "fig1.png")]


def fig2(out: Path, opts) -> list[Path]:
    """GMR-based GP: prior mean and 10 samples; posterior with 3 via-points and 3 samples; to 1.25 × the duration."""
    letter = opts.letter
    demos, t_demo = letter.demos, letter.t_demo
    gmr = _letters.fit_gmr(letter)
    gp = _letters.fit_gp(gmr, letter, opts.quick)
    post = gp.condition(letter.t_via, letter.y_via, common.VIA_NOISE)
    t = extrapolated_times(letter)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), constrained_layout=True)
    color = COLORS["GMR-based GP"]
    mean, cov = gp.predict(t)
    trajectory_panels(axes[0], demos, t_demo, t[:, 0], mean, cov, color, "prior mean ± σ",
                      samples=gp.sample(t, 10, random_state=1))
    axes[0, 0].set_title("prior: mean (= GMR) and 10 samples")
    mean_p, cov_p = post.predict(t)
    trajectory_panels(axes[1], demos, t_demo, t[:, 0], mean_p, cov_p, color, "posterior mean ± σ",
                      via=(letter.t_via, letter.y_via), samples=post.sample(t, 3, random_state=2),
                      prior_mean=mean)
    axes[1, 0].set_title("posterior: 3 via-points and 3 samples")
    for row in axes:
        for ax in row[1:]:
            shade_extrapolation(ax, t_demo[-1], t[-1, 0])
            ax.set_xlim(min(0.0, letter.t_via[0, 0]) - 0.03 * t[-1, 0], t[-1, 0])
    for ax in axes.ravel():
        ax.legend(loc="upper right" if ax in axes[:, 0] else "lower left", fontsize=7)
    ls = ", ".join(f"{v:.2f}" for v in gp.lengthscales_)
    fig.suptitle(f"Fig. 2 — GMR-based GP on {letter.source} (C = {letter.n_components}, fitted lengthscales {ls} s)"
                 f"\n{via_label(letter)}, noise {common.VIA_NOISE:g}; t > {t_demo[-1]:g} s extrapolated")
    return [save(fig, out, "fig2.png")]


def _fig3_panel(out, name, title, gp, via, gmr, n_samples=3):
    t = common.FIG3_T
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    for mu, cov in zip(gmr.gmm.means_, gmr.gmm.covariances_):
        e = common.ellipse(mu, cov)
        ax.fill(e[:, 0], e[:, 1], color="0.85", lw=0)
    gmr_mean, _gmr_cov = gmr.predict(t)
    ax.plot(t[:, 0], gmr_mean[:, 0], "k--", lw=1, label="GMR mean")
    model = gp if via is None else gp.condition(*via)
    mean, cov = model.predict(t)
    band(ax, t[:, 0], mean[:, 0], cov[:, 0, 0], COLORS["GMR-based GP"],
         "GMR-based GP mean ± σ" if via is None else "posterior mean ± σ")
    for s in model.sample(t, n_samples, random_state=3):
        ax.plot(t[:, 0], s[:, 0], color=COLORS["GMR-based GP"], lw=0.7, alpha=0.8)
    if via is not None:
        ax.scatter(via[0][:, 0], via[1][:, 0], **VIA, label="via-points")
    ax.set_xlim(t[0, 0], t[-1, 0])
    ax.set_ylim(-0.8, 2.8)
    ax.set_xlabel("t")
    ax.set_ylabel("y")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    return save(fig, out, name)


def fig3(out: Path, opts) -> list[Path]:
    """The paper's 1-D example: GMM (gray ellipses), GMR mean, GMR-based GP prior/posterior with 3 samples."""
    gmr = common.fig3_gmr()
    base = gmrgp.GMRGP(gmr, lengthscales=1.0, noise_variance=1e-4)
    c = common.FIG3_VIA_C
    return [
        _fig3_panel(out, "fig3a.png", "(a) prior, no via-point (ℓ = 1, σ² = 1e-4)", base, None, gmr),
        _fig3_panel(out, "fig3b.png", "(b) via-points (0.3, 1.5), (2.4, 0.3)", base, common.FIG3_VIA_B, gmr),
        _fig3_panel(out, "fig3c.png", "(c) plus via-point (1.0, 1.0)", base, c, gmr),
        _fig3_panel(out, "fig3d.png", "(d) as (c), lengthscales 0.1 and 5 for the two components",
                    gmrgp.GMRGP(gmr, lengthscales=[0.1, 5.0], noise_variance=1e-4), c, gmr),
        _fig3_panel(out, "fig3e.png", "(e) as (c), noise variance 0.1",
                    gmrgp.GMRGP(gmr, lengthscales=1.0, noise_variance=0.1), c, gmr),
    ]


def appendix(out: Path, opts) -> list[Path]:
    """ProMP, KMP and GMR-based GP on the B with the same via-points; KMP on the 1-D example; GMR step by step."""
    letter = opts.letter
    demos, t_demo = letter.demos, letter.t_demo
    methods = _letters.fit_methods(letter, quick=opts.quick)
    t0 = min(t_demo[0], letter.t_via[0, 0])  # from the first via-point when it comes before the data (t = 0)
    t = np.linspace(t0, t_demo[-1], t_demo.size + 1)[:, None]
    via = (letter.t_via, letter.y_via)
    paths = []

    fig, axes = plt.subplots(3, 3, figsize=(13, 11), constrained_layout=True)
    for row, name in enumerate(("ProMP", "KMP", "GMR-based GP")):
        m = methods[name]
        mean, cov = m.posterior.predict(t)
        trajectory_panels(axes[row], demos, t_demo, t[:, 0], mean, cov, COLORS[name], f"{name} mean ± σ",
                          via=via, prior_mean=m.prior.predict(t)[0])
        axes[row, 0].set_title(name)
        axes[row, 0].legend(loc="upper right", fontsize=7)
    k = common.KMP_SETTINGS
    fig.suptitle(f"Appendix — {letter.source}, C = {letter.n_components}\nProMP (20 basis functions, reg "
                 f"{common.PROMP_SETTINGS['reg']:g}), KMP (GMR reference, λ = {k['lambda_mean']:g}, "
                 f"λ_c = {k['lambda_cov']:g}, Matérn 5/2 ℓ = {k['lengthscale']:g} s) and the GMR-based GP\n"
                 f"{via_label(letter)} (noise {common.VIA_NOISE:g})")
    paths.append(save(fig, out, "appendix_b.png"))
    paths.append(appendix_kmp_1d(out))

    # GMR with via-points fused step by step: exact at the via-points, jumps at the window edges
    m = methods["GMR (via-points step by step)"]
    tf = np.linspace(t0, t_demo[-1], 2000)[:, None]
    mean, cov = m.posterior.predict(tf)
    gmr_mean, gmr_cov = m.prior.predict(tf)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2), constrained_layout=True)
    demos_2d(axes[0], demos)
    axes[0].plot(gmr_mean[:, 0], gmr_mean[:, 1], "k--", lw=1, label="GMR mean")
    axes[0].plot(mean[:, 0], mean[:, 1], color=COLORS["GMR"], lw=1.5, label="GMR fused with via-points")
    axes[0].scatter(letter.y_via[:, 0], letter.y_via[:, 1], **VIA, label="via-points")
    axes[0].legend(loc="upper right", fontsize=7)
    for d in range(2):
        ax = axes[d + 1]
        demos_time(ax, t_demo, demos, d)
        ax.plot(tf[:, 0], gmr_mean[:, d], "k--", lw=1)
        band(ax, tf[:, 0], mean[:, d], cov[:, d, d], COLORS["GMR"], "fused mean ± σ")
        ax.scatter(letter.t_via[:, 0], letter.y_via[:, d], **VIA)
        for tv in letter.t_via[:, 0]:
            for edge in (tv - common.GMR_VIA_WINDOW, tv + common.GMR_VIA_WINDOW):
                if tf[0, 0] <= edge <= tf[-1, 0]:
                    ax.axvline(edge, color="0.6", lw=0.6, ls=":")
        ax.legend(loc="best", fontsize=7)
    fig.suptitle(f"Appendix — GMR with via-points fused step by step (window ±{common.GMR_VIA_WINDOW} s): exact at the"
                 " via-points but discontinuous at the window edges (dotted)")
    paths.append(save(fig, out, "appendix_gmr_via.png"))
    return paths


def appendix_kmp_1d(out: Path) -> Path:
    """KMP on the 1-D example with the paper's settings (Gaussian kernel, σ_l = 1), beside the GMR-based GP."""
    gmr1 = common.fig3_gmr()
    tt = common.FIG3_T
    x_ref = np.linspace(-0.8, 2.8, KMP_1D["n_ref"])[:, None]
    xv, yv = common.FIG3_VIA_C
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True, sharey=True)
    gmr_mean, gmr_cov = gmr1.predict(tt)
    kmp = gmrgp.KMP(gmr1, x_ref, lambda_mean=KMP_1D["lambda_mean"], lambda_cov=KMP_1D["lambda_cov"], kernel="rbf",
                    lengthscale=KMP_1D["lengthscale"])
    settings = (f"Gaussian kernel σ_l = {KMP_1D['lengthscale']:g}, λ = {KMP_1D['lambda_mean']:g}, "
                f"λ_c = {KMP_1D['lambda_cov']:g}, N = {KMP_1D['n_ref']}")
    for ax, (title, model) in zip(axes, (
            (f"KMP prior (no via-point): {settings}", kmp),
            ("KMP with the via-points of Fig. 3(c) (variance 1e-4)", kmp.condition(xv, yv, 1e-4)))):
        band(ax, tt[:, 0], gmr_mean[:, 0], gmr_cov[:, 0, 0], "0.5", "GMR mean ± σ (reference)", alpha=0.2, lw=1,
             ls="--")
        mean, cov = model.predict(tt)
        band(ax, tt[:, 0], mean[:, 0], cov[:, 0, 0], COLORS["KMP"], "KMP mean ± σ")
        if model is not kmp:
            gp_post = gmrgp.GMRGP(gmr1, 1.0, 1e-4).condition(xv, yv)
            gm, gc = gp_post.predict(tt)
            band(ax, tt[:, 0], gm[:, 0], gc[:, 0, 0], COLORS["GMR-based GP"], "GMR-based GP mean ± σ (Fig. 3c)",
                 alpha=0.15, lw=1.5)
            ax.scatter(xv[:, 0], yv[:, 0], **VIA, label="via-points")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("t")
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel("y")
    axes[0].set_ylim(-0.8, 2.8)
    return save(fig, out, "appendix_kmp_1d.png")


def fig5a(out: Path, opts) -> list[Path]:
    """The peg-in-hole demonstrations over time with the GMM's C = 4 components (top) and GMR, MOGP and GMR-based GP
    in the new situation, overlaid per output (bottom); seed 0 of examples/peg_in_hole.py (its wiring, _peg.py)."""
    import _peg  # the experiment's wiring (robots, control): only this figure needs it

    from robots.peg import runs as experiment
    from robots.peg import task

    draw = task.draw_seed(task.SeedSpec(0))
    models, _ = experiment.fit_learners(draw.demos, _peg.learners(mogp_iterations=5 if opts.quick else 40))
    prior = models[experiment.PRIOR]
    via = task.via_point_rule(prior.predict_mean, draw.start, task.new_situation_scene(), jitter=draw.via_jitter)
    posts = experiment.posteriors(models, via)
    base = via.without("above-hole")
    td, t = task.demo_times(), task.plan_times()
    gmm = prior.gmm
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5), constrained_layout=True, sharex=True)
    for i, label in enumerate("xyz"):
        ax = axes[0, i]
        for k, (mu, cov) in enumerate(zip(gmm.means_, gmm.covariances_)):
            idx = [0, i + 1]
            e = common.ellipse(mu[idx], cov[np.ix_(idx, idx)])
            ax.fill(e[:, 0], e[:, 1], color="tab:blue", alpha=0.25, lw=0, label="GMM components (1σ)" if k == 0
                    else None)
            ax.plot(e[:, 0], e[:, 1], color="tab:blue", lw=0.8)
        for j, d in enumerate(draw.demos):
            ax.plot(td, d[:, i], color="0.35", lw=1, label="demonstrations" if j == 0 else None)
        ax.set_title(f"demonstrations, $y_{i + 1}$ ({label}), GMM C = {gmm.n_components}")
        ax.set_ylabel(f"$y_{i + 1}$ = {label} [m]")
        ax = axes[1, i]
        for j, d in enumerate(draw.demos):
            ax.plot(td, d[:, i], color="0.75", lw=1, label="demonstrations" if j == 0 else None)
        for name in ("GMR", "MOGP", "GMR-based GP"):
            mean, cov = posts[name].predict(t[:, None])
            band(ax, t, mean[:, i], cov[:, i, i], COLORS[name], f"{name} mean ± σ", alpha=0.2, lw=1.6)
        ax.scatter(base.times, base.positions[:, i], **VIA, label="via-points (GMR-based GP, MOGP)")
        ax.set_title(f"new situation, $y_{i + 1}$ ({label})")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"$y_{i + 1}$ [m]")
    axes[0, 0].legend(loc="upper left", fontsize=8)
    axes[1, 1].legend(loc="lower right", fontsize=8)  # the middle panel's lower right is empty
    fig.suptitle("Fig. 5(a) — peg-in-hole: 3 demonstrations and the GMM (top); the three methods in the new "
                 "situation (cylinder 20 cm lower, a box in the way), mean ± σ (bottom)")
    return [save(fig, out, "fig5a.png")]


FIGURES = {"fig1": fig1, "fig2": fig2, "fig3": fig3, "appendix": appendix, "fig5a": fig5a}
NEEDS_LETTER = ("fig1", "fig2", "appendix")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     epilog="Without --data: the generated letter B (gmrgp.make_letter_b, fixed seed) "
                                            "with the paper's bounds; with --data the library's default bounds.")
    parser.add_argument("which", choices=[*FIGURES, "all"])
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNG files")
    parser.add_argument("--quick", action="store_true", help="few optimiser iterations (for tests)")
    parser.add_argument("--mogp-q", type=positive_int, default=1, metavar="Q",
                        help="Fig. 1: number of MOGP kernels (default 1, the paper's setting)")
    _letters.add_data_arguments(parser)
    args = parser.parse_args(argv)
    check_outputs(parser, folders={"--out": args.out})
    names = list(FIGURES) if args.which == "all" else [args.which]
    letter = None
    if any(n in NEEDS_LETTER for n in names) or args.data is not None:
        letter = _letters.load_letter(parser, args.data, args.components, args.demos, args.demo_id)
        if letter.selection is not None:
            print(f"--components auto: C = {letter.n_components} (BIC over "
                  f"{letter.selection.candidates[0]}..{letter.selection.candidates[-1]})")
    opts = argparse.Namespace(quick=args.quick, mogp_q=args.mogp_q, letter=letter)
    with threadpool_limits(1):
        for name in names:
            for path in FIGURES[name](args.out, opts):
                print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
