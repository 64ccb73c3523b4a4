"""The stopping study's report: figures, report.md, report.csv, calibration.csv and report.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from monitor.options import ALLOCATIONS

from ..tables import csv_text, fmt, markdown_table
from .grid import REFERENCE_SEED, TRUE_N
from .summary import GROUP_KEYS, TARGET, groups

if TYPE_CHECKING:
    from . import Study

__all__ = ["markdown", "stop_lines", "write_figures", "write_reports"]

#: The spp levels of the report's calibration table.
SPP_LEVELS = tuple(2**k for k in range(1, 16))


def _figure(width=6.4, height=4.0, ncols=1):
    from monitor.display import new_figure

    fig = new_figure(width * ncols, height)
    return fig, [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]


def _save(fig, path: Path) -> str:
    from monitor.display import save_figure

    return str(save_figure(fig, path))


def _series(rows, field_name):
    """(spp, mean of ``field_name`` over seeds) by pass index."""
    by: dict = {}
    for r in rows:
        for t in r["trace"]:
            if t[field_name] is not None:
                by.setdefault(t["pass_index"], []).append((t["spp"], t[field_name]))
    ks = sorted(by)
    return (np.array([np.mean([a for a, _ in by[k]]) for k in ks]),
            np.array([np.mean([b for _, b in by[k]]) for k in ks]))


def _log_axes(ax, threshold=None):
    ax.set_xscale("log")
    ax.set_xlabel("samples per pixel")
    ax.grid(True, which="both", alpha=0.3)
    if threshold is not None:
        ax.axhline(threshold, color="0.3", linestyle="--", linewidth=1.0, label=f"threshold {threshold:g}")


def plot_traces(rows, path, threshold) -> str:
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig, axes = _figure(5.0, 4.0, len(policies))
    for ax, policy in zip(axes, policies):
        for c, allocation in enumerate(ALLOCATIONS):
            group = [r for r in rows if r["policy"] == policy and r["allocation"] == allocation]
            for i, r in enumerate(group):
                t = [x for x in r["trace"] if x["distance"] is not None]
                ax.plot([x["spp"] for x in t], [x["distance"] for x in t], color=f"C{c}", alpha=0.3, lw=0.8,
                        label=f"estimate, {allocation}" if i == 0 else None)
                ax.plot(r["stop_spp"], r["stop_estimate"] or np.nan, "v", color=f"C{c}", ms=4, alpha=0.7)
            if group:
                x, y = _series(group, "true_distance")
                ax.plot(x, y, color=f"C{c}", lw=2.0, ls=":", label=f"true (mean), {allocation}")
        _log_axes(ax, threshold)
        ax.set_yscale("log")
        ax.set_ylabel(r"distance ($\Delta E_L$)")
        ax.set_title(f"policy {policy}")
        ax.legend(fontsize="x-small")
    return _save(fig, Path(path))


def plot_stop_vs_oracle(rows, path) -> str:
    """spp at stop against oracle spp; each policy x allocation nudged sideways (spp are discrete)."""
    fig, (ax,) = _figure(5.5, 5.0)
    markers = {"previous": "o", "split": "s", "reference": "^"}
    kinds = [(p, a) for p in markers for a in ALLOCATIONS]
    done = [r for r in rows if r["oracle_spp"] is not None]
    values = [r["stop_spp"] for r in rows] + [r["oracle_spp"] for r in done]
    lo, hi = min(values), max(values)
    nudge = 0.006 * (hi - lo + 4 * rows[0]["pass_spp"])
    points: dict = {}  # runs at the same point are drawn once, the marker's area counting them
    for r in done:
        key = (r["policy"], r["allocation"], r["oracle_spp"], r["stop_spp"])
        count, false = points.get(key, (0, 0))
        points[key] = (count + 1, false + r["false_stop"])
    for (policy, allocation, oracle, stop), (count, false) in points.items():
        i = kinds.index((policy, allocation))
        ax.scatter(oracle + nudge * (i - 2.5), stop, marker=markers[policy], s=16 * count, alpha=0.6,
                   color=f"C{ALLOCATIONS.index(allocation)}", edgecolors="red" if false else "none")
    ax.plot([lo, hi], [lo, hi], color="0.3", lw=1.0, label="stop = oracle")
    for p, m in markers.items():
        ax.scatter([], [], marker=m, color="0.5", label=p)
    for a in ALLOCATIONS:
        ax.scatter([], [], marker="o", color=f"C{ALLOCATIONS.index(a)}", label=a)
    ax.scatter([], [], marker="o", color="white", edgecolors="red", label="false stop")
    if hi > 8 * lo:
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel("oracle spp (true distance first below the threshold; nudged per kind)")
    ax.set_title("marker area: number of runs; red edge: false stops among them", fontsize="small")
    ax.set_ylabel("spp at the monitor's stop")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="x-small")
    return _save(fig, Path(path))


def plot_adaptive_vs_uniform(rows, path, threshold) -> str:
    fig, (ax,) = _figure()
    uniform = [r for r in rows if r["allocation"] == "uniform"]
    seen = set()
    if uniform:  # uniform renders are the same under every policy: one curve
        first = uniform[0]["policy"]
        x, y = _series([r for r in uniform if r["policy"] == first], "true_distance")
        ax.plot(x, y, color="C1", lw=2, label="uniform")
    for i, policy in enumerate(dict.fromkeys(r["policy"] for r in rows)):
        group = [r for r in rows if r["allocation"] == "adaptive" and r["policy"] == policy]
        if group and policy not in seen:
            seen.add(policy)
            x, y = _series(group, "true_distance")
            ax.plot(x, y, color="C0", lw=1.5, ls=("-", "--", ":")[i % 3], label=f"adaptive ({policy} maps)")
    _log_axes(ax, threshold)
    ax.set_yscale("log")
    ax.set_ylabel(r"true distance ($\Delta E_L$, mean over seeds)")
    ax.legend(fontsize="small")
    return _save(fig, Path(path))


def plot_calibration(rows, path, threshold) -> str:
    fig, (left, right) = _figure(6.0, 4.2, 2)
    for c, allocation in enumerate(ALLOCATIONS):
        group = [r for r in rows if r["policy"] == "previous" and r["allocation"] == allocation]
        if not group:
            continue
        curves = {}
        for name, style in (("raw_distance", "--"), ("distance", "-"), ("lag1_raw", ":"), ("true_distance", "-.")):
            x, y = _series(group, name)
            curves[name] = dict(zip(x, y))
            left.plot(x, y, color=f"C{c}", ls=style, label=f"{_LABELS[name]}, {allocation}")
        for name, style in (("raw_distance", "--"), ("distance", "-"), ("lag1_raw", ":")):
            xs = [s for s in curves[name] if s in curves["true_distance"]]
            right.plot(xs, [curves["true_distance"][s] / curves[name][s] for s in xs], color=f"C{c}", ls=style,
                       label=f"true / {_LABELS[name]}, {allocation}")
    _log_axes(left, threshold)
    left.set_yscale("log")
    left.set_ylabel(r"distance ($\Delta E_L$, mean over seeds)")
    left.set_title("policy previous")
    left.legend(fontsize="x-small")
    _log_axes(right)
    right.axhline(1.0, color="0.3", lw=1.0)
    right.set_ylabel("ratio of the means")
    right.legend(fontsize="x-small")
    return _save(fig, Path(path))


_LABELS = {"raw_distance": "raw (lag half)", "distance": "calibrated", "lag1_raw": "raw previous pass (lag 1)",
           "true_distance": "true"}


def _name(r) -> str:
    return r["policy"] + ("" if r["lag"] is None else f" (lag {r['lag']})")


def _combo(r) -> str:
    return f"threshold {r['threshold']:g}, pass {r['pass_spp']} spp, scale {r['scale']:g}"


def stop_lines(summary) -> list[str]:
    """The Markdown table of stop quality."""
    return markdown_table(
        ("setting", "policy", "allocation", "runs", "converged stops", "false stops", "false-stop rate",
         "spp at stop / oracle: median [IQR]", "median spp at stop", "median oracle spp",
         "mean true distance at stop (max)", "mean p95 at stop", f">= {TARGET:.0%} good stops"),
        [(_combo(s), _name(s), s["allocation"], s["runs"], s["converged_stops"], s["false_stops"],
          "n/a" if s["false_stop_rate"] is None else f"{s['false_stop_rate']:.0%}",
          f"{fmt(s['stop_over_oracle_median'])} [{fmt(s['stop_over_oracle_q25'])}, {fmt(s['stop_over_oracle_q75'])}]",
          s["stop_spp_median"], s["oracle_spp_median"],
          f"{fmt(s['true_at_stop_mean'])} ({fmt(s['true_at_stop_max'])})", s["p95_at_stop_mean"],
          "yes" if s["meets_target"] else "no") for s in summary["stops"]])


def _noise_words(rows) -> str:
    """What the true distance took out: the reference's own noise (docs/stopping.md), or nothing."""
    noise = next((r.get("reference_noise") for r in rows if r.get("reference_noise") is not None), None)
    return ("its own noise not known (no even and odd halves), nothing taken out" if noise is None else
            f"its own noise, {noise:.3g} Delta E_L (its even and odd passes), taken out in quadrature")


def markdown(study: Study, command: str | None) -> str:
    g, s = study.grid, study.summary
    lines = [
        "# Perceptual-stopping study",
        "",
        f"Bundled Cornell box at {g.resolution} x {g.resolution} px; policies {', '.join(g.policies)}; "
        f"thresholds {', '.join(f'{t:g}' for t in g.thresholds)}; passes of {', '.join(map(str, g.pass_spp))} spp; "
        f"{' and '.join(g.allocations)} allocation; {len(g.seeds)} seeds ({g.seeds[0]}..{g.seeds[-1]}); "
        f"patience {g.patience}; lag {', '.join(map(str, g.lags))} (policy previous); scale {'default' if g.scale is None else format(g.scale, 'g')}; "
        f"the monitor's centres: at most {g.n}, {g.sampling}; "
        f"max {g.max_spp} spp; runs go on to {g.tail:g} x the later of stop and oracle. True distance: global "
        f"distance (n = {TRUE_N}, centres fixed per pass) to the "
        f"reference {study.reference} ({g.reference_spp} spp, seed {REFERENCE_SEED}), {_noise_words(study.rows)}. "
        f"{len(study.rows)} runs.",
        "",
    ]
    if command:
        lines += ["Command:", "", f"    {command}", ""]
    lines += [
        "## When the monitor stops",
        "",
        "A false stop is a converged stop whose true distance is not below the threshold; the target is at "
        f"most {1 - TARGET:.0%} false stops over at least 10 seeds (with 10 seeds: none). The oracle spp is the "
        "first spp at which the true distance is below the threshold.",
        "",
        *stop_lines(s),
        "",
        "## Adaptive against uniform allocation",
        "",
        "Samples per pixel to bring the true distance below the threshold (the oracle spp), medians over "
        "the seeds where both reached it; the target is a ratio of at most 0.5. The interpolated oracle is "
        "the spp where the true distance crosses the threshold, interpolated in log-log between passes "
        "(free of the pass size's granularity).",
        "",
        *markdown_table(("setting", "policy (maps)", "seeds", "adaptive oracle spp", "uniform oracle spp",
                 "ratio of medians", "median paired ratio", "ratio, interpolated oracles",
                 "not reached (adaptive, uniform)"),
                [(_combo(a), _name(a), a["paired"], a["adaptive_oracle_median"], a["uniform_oracle_median"],
                  a["ratio_of_medians"], a["paired_ratio_median"], a["interpolated_ratio_of_medians"],
                  f"{a['adaptive_missing']}, {a['uniform_missing']}") for a in s["allocation"]]),
        "",
        "## Calibration: measured distance against the true distance",
        "",
        "Means over seeds at each spp, policy previous. raw: the distance the monitor measures (against "
        "the kept estimate at about half the spp, lag half, or lag passes back); calibrated: its estimate "
        "of the true distance; lag 1 raw: the literal previous-pass distance; lag 1 calibrated: that times "
        "sqrt(S / M). Ratios are means over seeds of true / measured. All passes are in calibration.csv.",
        "",
    ]
    cal = [c for c in s["calibration"] if c["policy"] == "previous"
           and any(abs(c["spp"] - level) < 1e-6 for level in SPP_LEVELS)]
    lines += markdown_table(
        ("setting", "allocation", "spp", "seeds", "raw", "calibrated", "lag 1 raw", "true", "true / raw",
         "true / calibrated", "true / lag 1 raw", "true / lag 1 calibrated"),
        [(_combo(c), c["allocation"], c["spp"], c["seeds"], c["raw"], c["estimate"], c["lag1_raw"], c["true"],
          c["true_over_raw"], c["true_over_estimate"], c["true_over_lag1_raw"], c["true_over_lag1_calibrated"])
         for c in cal])
    lines += [
        "",
        "## Replayed calibration",
        "",
        f"The smallest factor on the calibration (``scale``) at which at most {1 - TARGET:.0%} of the replayed "
        "converged stops have a true distance not below the threshold, from the recorded traces. A replayed "
        "stop beyond a trace's end is counted as good (the trace ends past the oracle).",
        "",
        *markdown_table(("setting", "policy", "allocation", "runs", "factor", "scale", "false-stop rate",
                 "median spp at stop / oracle", "stops beyond the trace"),
                [(_combo(r), _name(r), r["allocation"], r["runs"], r["factor"], r["suggested_scale"],
                  "n/a" if r["false_stop_rate"] is None else f"{r['false_stop_rate']:.0%}",
                  r["stop_over_oracle_median"], r["beyond_trace"]) for r in s["replay"]]),
        "",
        "## Figures",
        "",
        *(line for stem, line in FIGURES if any(Path(f).name.startswith(stem) for f in study.files)),
        "",
        f"Wall time {study.seconds:.0f} s.",
        "",
    ]
    return "\n".join(lines)


#: The report's line for each figure :func:`write_figures` may draw (by file name stem); only those drawn are listed.
FIGURES = (
    ("traces", "- traces: estimate per run and mean true distance against spp, threshold drawn (traces*.png)"),
    ("stop_vs_oracle", "- spp at stop against oracle spp (stop_vs_oracle*.png)"),
    ("adaptive_vs_uniform", "- adaptive against uniform: mean true distance against spp (adaptive_vs_uniform*.png)"),
    ("calibration", "- calibration: raw, calibrated, lag 1 and true distance, and their ratios (calibration*.png)"),
)


def write_reports(out: Path, study: Study, markdown: str) -> list[str]:
    from monitor.io import write_text

    s = study.summary
    stop_cols = list(s["stops"][0]) if s["stops"] else list(GROUP_KEYS)
    cal_cols = list(s["calibration"][0]) if s["calibration"] else list(GROUP_KEYS)
    contents = {
        "report.md": markdown,
        "report.csv": csv_text(s["stops"], stop_cols),
        "calibration.csv": csv_text(s["calibration"], cal_cols),
        "report.json": json.dumps(study.to_dict(), indent=1, allow_nan=False) + "\n",
    }
    return [str(write_text(out / name, text)) for name, text in contents.items()]


def write_figures(out: Path, rows) -> list[str]:
    # Policies differ in their default scale, so a figure holds every scale of a threshold and pass.
    combos = groups(rows, ("threshold", "pass_spp"))
    files = []
    for (threshold, pass_spp), group in combos.items():
        suffix = "" if len(combos) == 1 else f"-t{threshold:g}-p{pass_spp}"
        lags = list(dict.fromkeys(r["lag"] for r in group if r["lag"] is not None))
        main = [r for r in group if r["lag"] in (None, lags[0] if lags else None)]
        files.append(plot_traces(main, out / f"traces{suffix}.png", threshold))
        files.append(plot_stop_vs_oracle(group, out / f"stop_vs_oracle{suffix}.png"))
        if len({r["allocation"] for r in group}) == 2:
            files.append(plot_adaptive_vs_uniform(main, out / f"adaptive_vs_uniform{suffix}.png", threshold))
        if any(r["policy"] == "previous" for r in group):
            files.append(plot_calibration(main, out / f"calibration{suffix}.png", threshold))
    return files
