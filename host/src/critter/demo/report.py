"""The demo's report from results.json: scores, verdicts, the Figure 5.3 and 5.4 analogues,
`report.md` and `report.html`.

Score (issue 13): (learned − random) / (oracle − random) of the mean average normalized reward
at the last checkpoint. Verdict per evaluation, on its last 50 decisions (all if fewer): **rests**
if at least 80% of them are STOP, **spins** if at least 80% are one spin action, otherwise
**oscillates**; a learner's verdict is the one most of its evaluations at the last checkpoint
get. Heading error: the circular distance between the body's heading at an evaluation's end
and the oracle's resting heading.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections import Counter
from pathlib import Path

import numpy as np

# The scenario's text as a demo run read it, in its OUT: the run's simulators, the oracle, the
# figures and `critter reference OUT` read the world from it.
SCENARIO_FILE = "scenario.toml"

ACTIONS = ("STOP", "SPIN LEFT", "SPIN RIGHT")
VERDICT_WINDOW = 50
VERDICT_SHARE = 0.8
SCORE_BAR = 0.8
RULE = (
    f"over the last {VERDICT_WINDOW} decisions of an evaluation: rests if at least "
    f"{VERDICT_SHARE:.0%} are STOP, spins if at least {VERDICT_SHARE:.0%} are one spin action, "
    "else oscillates; a learner's verdict is its evaluations' majority at the last checkpoint"
)
PATH_SENSORS = ("MagX", "IrDistance2", "IrBeacon0", "Thermal0")


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def verdict(actions: list[int]) -> dict:
    last = actions[-VERDICT_WINDOW:]
    if not last:
        return {"verdict": "n/a", "switches": 0, "stop_share": 0.0}
    counts = Counter(last)
    n = len(last)
    switches = sum(1 for a, b in itertools.pairwise(last) if a != b)
    stop = counts.get(0, 0) / n
    spin = max(counts.get(1, 0), counts.get(2, 0)) / n
    v = "rests" if stop >= VERDICT_SHARE else "spins" if spin >= VERDICT_SHARE else "oscillates"
    return {"verdict": v, "switches": switches, "stop_share": round(stop, 3)}


# ---------------------------------------------------------------------- paths
def _trajectory(path: Path) -> np.ndarray:
    with path.open(newline="") as f:
        rows = [
            (int(r["tick"]), float(r["x"]), float(r["y"]), float(r["theta"]))
            for r in csv.DictReader(f)
        ]
    return np.array(rows, dtype=np.float64).reshape(-1, 4)


def attach_paths(results: dict, logs: Path) -> None:
    """The simulator's path (tick, x, y, θ every decision) of each evaluation at the last
    checkpoint, matched by the ticks of its step-log records."""
    cache: dict[int, np.ndarray] = {}
    for lr in results["learners"]:
        if not lr["checkpoints"]:
            continue
        for e in lr["checkpoints"][-1]["evaluations"]:
            p = e.get("pair")
            ticks = e.get("records", {}).get("tick")
            if p is None or not ticks:
                continue
            if p not in cache:
                f = logs / f"pair{p}-trajectory.csv"
                cache[p] = _trajectory(f) if f.is_file() else np.zeros((0, 4))
            t = cache[p]
            sel = t[(t[:, 0] > ticks[0] - 10) & (t[:, 0] <= ticks[-1] + 10)]
            if len(sel):
                e["path"] = [[int(r[0]), round(r[1], 4), round(r[2], 4), round(r[3], 4)]
                             for r in sel]  # fmt: skip
                e["final_heading_deg"] = math.degrees(sel[-1, 3]) % 360.0


# ---------------------------------------------------------------------- analysis
def analyse(results: dict) -> None:
    """Scores, random-beating and verdicts per learner, in place."""
    for lr in results["learners"]:
        if not lr["checkpoints"]:
            continue
        final = lr["checkpoints"][-1]
        learned = final["avg_reward"]
        o, r = lr["oracle"]["avg_reward"], lr["random"]["avg_reward"]
        score = None
        # A score needs an oracle told apart from random (the lower end of its 95% interval
        # above the random mean, the test a learner's "beats random" takes): with the two
        # level (a sensor nothing moves), its divisor is noise, and scores of 16 or −84 came.
        lr["oracle_beats_random"] = None if not (o and r) else o["ci95"][0] > r["mean"]
        if learned and o and r and lr["oracle_beats_random"] and o["mean"] - r["mean"] > 1e-9:
            score = (learned["mean"] - r["mean"]) / (o["mean"] - r["mean"])
        lr["score"] = score
        lr["oracle_minus_random"] = None if not (o and r) else o["mean"] - r["mean"]
        lr["beats_random"] = None if not (learned and r) else learned["ci95"][0] > r["mean"]
        per = []
        errors = []
        # The oracle's resting heading from each start heading (on a plateau of its maximum
        # it rests where it starts on it); older results have one target for all.
        targets = dict(
            zip(
                (round(h, 3) for h in results.get("headings_deg") or []),
                lr["oracle"].get("target_headings_deg") or [],
                strict=False,
            )
        )
        for e in final["evaluations"]:
            v = verdict(e.get("records", {}).get("action", []))
            e["verdict"] = v
            per.append(v["verdict"])
            # Only where the oracle rests (a spinning oracle's heading is where it stopped).
            target = targets.get(round(e.get("heading_deg", math.nan), 3))
            if target is None:
                target = lr["oracle"].get("target_heading_deg")
            resting = lr["oracle"].get("mode") == "rest"
            if resting and target is not None and e.get("final_heading_deg") is not None:
                err = abs(_wrap_deg(e["final_heading_deg"] - target))
                e["heading_error_deg"] = err
                errors.append(err)
        counts = Counter(per).most_common()
        lr["verdict"] = counts[0][0] if counts else "n/a"
        lr["verdict_counts"] = dict(counts)
        lr["heading_error_deg"] = float(np.median(errors)) if errors else None
    scores = [lr.get("score") for lr in results["learners"]]
    results["summary"] = {
        "score_bar": SCORE_BAR,
        "learners_at_bar": sum(1 for s in scores if s is not None and s >= SCORE_BAR),
        "learners": len(scores),
        "all_beat_random": all(lr.get("beats_random") for lr in results["learners"])
        if results["learners"]
        else None,
        "verdict_rule": RULE,
    }


# ---------------------------------------------------------------------- figures
def figure_5_3(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lrs = results["learners"]
    fig, axes = plt.subplots(2, 4, figsize=(14, 6.5), squeeze=False)
    for ax, lr in zip(axes.flat, lrs, strict=False):
        cps = [c for c in lr["checkpoints"] if c["avg_reward"]]
        x = [c["decisions"] for c in cps]
        y = [c["avg_reward"]["mean"] for c in cps]
        err = np.array([[m - c["avg_reward"]["ci95"][0], c["avg_reward"]["ci95"][1] - m]
                        for c, m in zip(cps, y, strict=True)]).T.reshape(2, -1)  # fmt: skip
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, color="#1f4e9c", label="learned")
        for key, colour, style in (("oracle", "#2b8a3e", "--"), ("random", "#c0392b", ":")):
            s = lr[key]["avg_reward"]
            if s:
                ax.axhline(s["mean"], color=colour, ls=style, label=key)
                ax.axhspan(s["ci95"][0], s["ci95"][1], color=colour, alpha=0.12)
        score = lr.get("score")
        ax.set_title(
            f"{lr['reward_sensor']}" + ("" if score is None else f"  (score {score:.2f})"),
            fontsize=10,
        )
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("learning steps (decisions)")
    c = results["config"]
    _finish_panels(
        fig, axes, len(lrs), path, "average normalized reward", "lower right",
        f"Learning curves, mean and 95% CI over {c['trials']}×{c['orientations']} evaluations "
        f"of {c['steps']} decisions (thesis Figure 5.3 analogue; {c['scenario']}, seed "
        f"{c['seed']})",
    )  # fmt: skip


def _finish_panels(fig, axes, used: int, path: Path, ylabel: str, legend: str, title: str):
    """The 2 × 4 learner panels' common ending: unused panels off, row labels, the legend of
    the first panel, the title, saved and closed."""
    import matplotlib.pyplot as plt

    for ax in axes.flat[used:]:
        ax.axis("off")
    axes[0][0].set_ylabel(ylabel)
    axes[1][0].set_ylabel(ylabel)
    axes[0][0].legend(fontsize=7, loc=legend)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_5_4(results: dict, path: Path) -> bool:
    """Top views of the evaluation paths of 4 learned policies at the last checkpoint: the body
    centre and its nose (0.19 m ahead) per start orientation, the oracle's heading dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from critter_sim.scenario import load_scenario

    # The world the run read, saved beside the figure (older runs: the scenario as named).
    saved = path.parent / SCENARIO_FILE
    sc = load_scenario(saved if saved.is_file() else results["config"]["scenario"])
    by_name = {lr["reward_sensor"]: lr for lr in results["learners"]}
    chosen = [by_name[n] for n in PATH_SENSORS if n in by_name] or results["learners"][:4]
    chosen = [lr for lr in chosen if lr["checkpoints"]]
    if not chosen:
        return False
    fig, axes = plt.subplots(1, len(chosen), figsize=(4.2 * len(chosen), 4.4), squeeze=False)
    colours = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2")
    any_path = False
    for ax, lr in zip(axes[0], chosen, strict=True):
        final = lr["checkpoints"][-1]
        seen: set[float] = set()
        for e in final["evaluations"]:
            if "path" not in e or e["heading_deg"] in seen:
                continue
            seen.add(e["heading_deg"])
            i = len(seen) - 1
            p = np.array(e["path"])
            nose_x = p[:, 1] + 0.19 * np.cos(p[:, 3])
            nose_y = p[:, 2] + 0.19 * np.sin(p[:, 3])
            col = colours[i % len(colours)]
            ax.plot(p[:, 1], p[:, 2], color=col, lw=0.8, alpha=0.6)
            ax.plot(nose_x, nose_y, color=col, lw=1.0, label=f"start {e['heading_deg']:g}°")
            ax.plot(nose_x[0], nose_y[0], "o", color=col, ms=5)
            ax.annotate("", (nose_x[-1], nose_y[-1]), (p[-1, 1], p[-1, 2]),
                        arrowprops=dict(arrowstyle="->", color=col, lw=2))  # fmt: skip
            any_path = True
        if lr["oracle"].get("mode") == "rest":
            for n, t in enumerate(oracle_targets(lr)):
                g = math.radians(t)
                ax.plot([sc.start.x, sc.start.x + 0.35 * math.cos(g)],
                        [sc.start.y, sc.start.y + 0.35 * math.sin(g)], "k--", lw=1,
                        label="oracle heading" if n == 0 else None)  # fmt: skip
        ax.add_patch(
            matplotlib.patches.Rectangle(
                (0, 0), sc.pen.width, sc.pen.height, fill=False, edgecolor="#333", lw=2
            )
        )
        ax.set_xlim(sc.start.x - 0.45, sc.start.x + 0.45)
        ax.set_ylim(sc.start.y - 0.45, sc.start.y + 0.45)
        ax.set_aspect("equal")
        ax.set_title(f"{lr['reward_sensor']}: {lr.get('verdict', '')}", fontsize=10)
        ax.legend(fontsize=7, loc="upper right")
        ax.set_xlabel("x (m, east)")
    axes[0][0].set_ylabel("y (m, north)")
    fig.suptitle(
        f"Evaluation paths after {chosen[0]['checkpoints'][-1]['decisions']} decisions: the "
        "nose's track per start orientation, arrow = final heading (thesis Figure 5.4 analogue)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return any_path


# ---------------------------------------------------------------------- text
def figure_aliasing(results: dict, path: Path) -> bool:
    """Per learner: the expected reward of resting at each heading, and what the thesis
    features make of it (the value of the feature cells its readings fall in)."""
    lrs = [lr for lr in results["learners"] if lr.get("feature_ceiling")]
    if not lrs:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(14, 6.5), squeeze=False)
    for ax, lr in zip(axes.flat, lrs, strict=False):
        fc = lr["feature_ceiling"]
        h = fc["curve"]["heading_deg"]
        ax.plot(h, fc["curve"]["reward"], color="#1f4e9c", lw=1.2, label="reward at rest")
        ax.plot(h, fc["curve"]["cell_value"], color="#e67e22", lw=1.0,
                label="value of its feature cells")  # fmt: skip
        ax.axhline(fc["cell_best"], color="#e67e22", ls="--", lw=0.8, label="best cell")
        ax.axhline(fc["mean"], color="#c0392b", ls=":", lw=0.8, label="mean over headings")
        if lr["oracle"].get("mode") == "rest":
            for n, t in enumerate(oracle_targets(lr)):
                ax.axvline(t % 360.0, color="#2b8a3e", ls="--", lw=0.8,
                           label="oracle heading" if n == 0 else None)  # fmt: skip
        sc = fc.get("score")
        ax.set_title(
            f"{lr['reward_sensor']}" + ("" if sc is None else f"  (ceiling {sc:.2f})"),
            fontsize=10,
            color="#c0392b" if sc is not None and sc < SCORE_BAR else "black",
        )
        ax.set_xlim(0, 360)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("heading at rest (°)")
    c = results["config"]
    _finish_panels(
        fig, axes, len(lrs), path, "normalized reward", "upper right",
        f"What the thesis features tell apart at the learning spot ({c['scenario']}, seed "
        f"{c['seed']}): where the orange curve falls short of the blue peak, the features "
        "alias the best heading with worse ones",
    )  # fmt: skip
    return True


def _reference_section(results: dict) -> list[str]:
    """The exact fixed point's policies beside the robot's (`critter reference OUT`)."""
    lrs = [lr for lr in results["learners"] if lr.get("reference")]
    if not lrs:
        return []
    ref = results.get("reference") or {}
    pr = ref.get("protocol") or {}

    def num(x: float | None, digits: int = 2) -> str:
        return "n/a" if x is None else f"{x:.{digits}f}"

    lines = [
        "",
        "## The exact fixed point on this run's features and data (`critter reference`)",
        "",
        "Per learner, least-squares policy iteration to the Greedy-GQ(λ) fixed point (its own "
        "γ and λ, ρ cut to 0 off the greedy action as on the robot) on the "
        f"{ref.get('transitions', 0):,} logged transitions, coded by the robot's tile coder; "
        "its greedy policy and the robot's weights are evaluated alike in the simulator "
        f"({pr.get('steps', '?')} decisions from {pr.get('orientations', '?')} headings"
        + (
            " (the run's start headings: "
            + ", ".join(f"{h:.0f}°" for h in pr["headings_deg"])
            + ")"
            if pr.get("headings_deg")
            else ""
        )
        + ", "
        f"simulator seeds {pr.get('seeds', '?')}, learning off) and scored against this run's "
        "random and oracle levels. A learner below the bar whose fixed point reaches it was "
        "held back by its course (step sizes, a finite run); one whose fixed point also falls "
        "short was held back by what its features and experience can tell it.",
        "",
        "| learner | reward | robot (demo trials) | robot (same protocol) | fixed point | "
        "iterations |",
        "|---|---|---|---|---|---|",
    ]
    for lr in lrs:
        r = lr["reference"]
        it = f"{r['iterations']}" + ("" if r["converged"] else " (policies cycle)")
        lines.append(
            f"| {lr['learner']} | {lr['reward_sensor']} | {num(lr.get('score'))} | "
            f"{num(r.get('robot_score'))} | {num(r.get('score'))} | {it} |"
        )
    reach = [lr["reward_sensor"] for lr in lrs if (lr["reference"].get("score") or 0) >= SCORE_BAR]
    lines += [
        "",
        f"The fixed point reaches the bar of {SCORE_BAR} for **{len(reach)} of {len(lrs)}**"
        + (f" ({', '.join(reach)})." if reach else "."),
    ]
    if ref.get("plot"):
        lines += ["", f"![fixed point]({Path(ref['plot']).name})"]
    return lines


def _ceiling(score: float) -> str:
    """Two decimals, three where two would round a ceiling below the bar up to it."""
    text = f"{score:.2f}"
    return f"{score:.3f}" if score < SCORE_BAR <= float(text) else text


def _fmt(s: dict | None) -> str:
    if not s:
        return "n/a"
    return f"{s['mean']:.3f} [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]"


def oracle_targets(lr: dict) -> list[float]:
    """The oracle's resting headings for a learner: one per start heading where they differ (a
    plateau of its maximum), else its one target; none if it records none."""
    per_start = lr["oracle"].get("target_headings_deg") or []
    if per_start:
        return sorted({round(t % 360.0, 1) for t in per_start})
    t = lr["oracle"].get("target_heading_deg")
    return [] if t is None else [t]


def _cell(text: str) -> str:
    """Outside text in a table cell: a `|` would end the cell."""
    return str(text).replace("|", "\\|")


def markdown(results: dict, figures: dict[str, bool]) -> str:
    c, f = results["config"], results["facts"]
    lines = []
    title = "critter demo: the thesis robot experiment (§5.2–5.3) on the firmware"
    lines.append(f"# {title}")
    if results["partial"]:
        fail = results.get("failed") or {}
        lines += [
            "",
            f"**PARTIAL RESULTS**: the run stopped in phase `{fail.get('phase', '?')}` "
            f"({fail.get('reason', 'unknown')}). Only what was measured before is shown.",
        ]
    lines += [
        "",
        f"Scenario `{c['scenario']}`, seed {c['seed']}, board `{c['board']}`, "
        f"{c['decisions']:,} learning decisions, checkpoints "
        f"{', '.join(f'{x:,}' for x in c['checkpoints'])}; per learner and checkpoint "
        f"{c['trials']} trials × {c['orientations']} start headings "
        f"({', '.join(f'{h:g}°' for h in results['headings_deg'])}) × {c['steps']} decisions"
        + (" (QUICK: the CI size, not the thesis protocol)" if c["quick"] else "")
        + ".",
        "",
        "One departure from §5.2.8: the trials use the learning run's calibration ranges "
        "(uploaded to each trial pair, then the weights pushed), because a new calibration "
        "starts a new experiment.",
    ]
    s = results.get("summary")
    if s and not any(lr["checkpoints"] for lr in results["learners"]):
        lines += ["", "No learner was evaluated before the run stopped."]
    elif s:
        lines += [
            "",
            f"**{s['learners_at_bar']} of {s['learners']} learners** reach a score of "
            f"{s['score_bar']} at the last checkpoint; every learner beats random (lower end of "
            f"its 95% CI above the random mean): **{'yes' if s['all_beat_random'] else 'no'}**.",
        ]
    lines += ["", "## Learners", ""]
    cps = sorted({cp["decisions"] for lr in results["learners"] for cp in lr["checkpoints"]})
    head = ["learner", "reward sensor"] + [f"{d:,}" for d in cps]
    head += ["oracle", "random", "score", "beats random", "verdict", "heading error",
             "feature ceiling"]  # fmt: skip
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for lr in results["learners"]:
        by = {cp["decisions"]: cp for cp in lr["checkpoints"]}
        row = [str(lr["learner"]), lr["reward_sensor"]]
        row += [_fmt(by[d]["avg_reward"]) if d in by else "" for d in cps]
        o = lr["oracle"]
        row.append(_fmt(o["avg_reward"]) + (f" ({o['mode']})" if o.get("mode") else ""))
        row.append(_fmt(lr["random"]["avg_reward"]))
        sc = lr.get("score")
        no_gap = lr.get("oracle_beats_random") is False
        row.append("n/a (oracle ≈ random)" if no_gap else "n/a" if sc is None else f"**{sc:.2f}**")
        br = lr.get("beats_random")
        row.append("n/a" if br is None else "yes" if br else "no")
        counts = lr.get("verdict_counts") or {}
        n = sum(counts.values())
        split = ", ".join(f"{k} {c}/{n}" for k, c in counts.items())
        row.append(f"{lr.get('verdict', 'n/a')} ({split})" if split else lr.get("verdict", "n/a"))
        he = lr.get("heading_error_deg")
        row.append("n/a" if he is None or o.get("mode") != "rest" else f"{he:.0f}°")
        fc = (lr.get("feature_ceiling") or {}).get("score")
        row.append("n/a" if fc is None else _ceiling(fc) + (" ⚠" if fc < SCORE_BAR else ""))
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "Cells: mean average normalized reward [95% CI: " + f["ci_method"] + "]. Score: "
        "(learned − random) / (oracle − random) at the last checkpoint, where the oracle beats "
        "random (the lower end of its interval above the random mean; n/a otherwise: no policy "
        "can be told from random on that sensor here). Oracle: the simulator's "
        "best of resting at the swept best heading or spinning either way (its mode in "
        "brackets), run by the simulator with the learning run's ranges, same scenario and "
        "start headings. Random: the firmware's own behaviour policy (§5.2.2), rewards from its "
        "step log. Verdict rule: " + (s["verdict_rule"] if s else RULE) + ". Heading error: "
        "median over evaluations of the distance between the final heading and the oracle's "
        "resting heading (only where the oracle rests). Feature ceiling: the highest score a "
        "policy on the thesis features can expect at the learning spot (below).",
    ]
    capped = [
        lr for lr in results["learners"]
        if (lr.get("feature_ceiling") or {}).get("score") is not None
        and lr["feature_ceiling"]["score"] < SCORE_BAR
    ]  # fmt: skip
    if any(lr.get("feature_ceiling") for lr in results["learners"]):
        lines += [
            "",
            "## What the features let a policy reach (feature ceiling)",
            "",
            "The learners see the world through the thesis tile coder only (MagX, IrDistance2 "
            "and WheelSpeed0; 8 bins, 4 tilings; at rest the wheel speed is 0). In the "
            "simulator, at the learning spot and with this run's ranges, the robot rests at "
            "each of 360 headings for 20 noisy readings; each set of active features is valued "
            "at the mean expected reward of the readings that fall in it. The best such value "
            "(or spinning, if better) is the most a policy acting on the features can expect; "
            "its score, (ceiling − mean over headings) / (oracle − mean over headings), is the "
            "feature ceiling. A ceiling below the bar of "
            f"{SCORE_BAR} means the bar is out of reach at this spot for a physical reason: "
            "the sensors the tile coder joins do not tell the rewarding heading from others.",
        ]
        if capped:
            names = ", ".join(
                f"{lr['reward_sensor']} ({_ceiling(lr['feature_ceiling']['score'])})"
                for lr in capped
            )
            lines += [
                "",
                f"Below the bar here: **{names}**: no learning on these features lifts a "
                "score above its ceiling at this spot.",
            ]
        else:
            lines += ["", "Every learner's ceiling is at or above the bar here."]
        if figures.get("aliasing"):
            lines += ["", "![feature ceiling](aliasing.png)"]
    lines += _reference_section(results)
    if figures.get("fig53"):
        lines += ["", "## Learning curves (Figure 5.3 analogue)", "", "![Figure 5.3](fig53.png)"]
    if figures.get("fig54"):
        lines += ["", "## Learned policies (Figure 5.4 analogue)", "", "![Figure 5.4](fig54.png)"]
    lines += ["", "## Run facts", "", "| fact | value |", "|---|---|"]
    be = f.get("bit_exact")
    facts = [
        ("seed", c["seed"]),
        ("commit", f"`{f['commit']}`"),
        ("board", c["board"]),
        ("scenario", _cell(c["scenario"])),
        ("wall time, whole run", f"{f.get('wall_s', 0):.1f} s"),
    ]
    rf = f.get("resumed_from")
    if rf:
        prev = ", ".join(
            f"{k} {v:.1f} s" + (f" ({rf['ticks_per_second'][k]['per_second']:,.0f} ticks/s)"
                                if k in (rf.get("ticks_per_second") or {}) else "")
            for k, v in (rf.get("phases") or {}).items()
        )  # fmt: skip
        facts.append(
            ("learning run", f"resumed from `{rf['dir']}` (commit `{rf['commit']}`): {prev}")
        )
    for name, secs in f["phases"].items():
        tps = f["ticks_per_second"].get(name)
        extra = "" if not tps else f" ({tps['ticks']:,} ticks, {tps['per_second']:,.0f} ticks/s)"
        facts.append((f"phase {name}", f"{secs:.1f} s{extra}"))
    if be is not None:
        facts.append(
            (
                "bit-exact replay",
                f"**{'identical' if be['identical'] else 'DIFFERENT'}**: {be['decisions']:,} "
                f"decisions replayed, robot at {be['robot_decisions']:,}; {be['how']}",
            )
        )
    lrn = results.get("learning") or {}
    if lrn.get("log"):
        facts.append(
            (
                "step log",
                f"{lrn['log']['records']:,} records, {lrn['log']['bytes']:,} bytes, "
                f"{lrn['log']['overwritten_chunks']} chunks overwritten before the learning "
                "log was pulled (before the trials)",
            )
        )
    evaluations = [
        e
        for lr in results.get("learners") or []
        for cp in lr.get("checkpoints") or []
        for e in cp.get("evaluations") or []
        if "faulted_decisions" in e
    ]
    if evaluations:
        hit = [e["faulted_decisions"] for e in evaluations if e["faulted_decisions"]]
        facts.append(
            (
                "safety stops during evaluations",
                f"{sum(hit):,} faulted decisions in {len(hit)} of {len(evaluations):,} "
                "evaluations (from each evaluation's step-log records; a faulted decision "
                "stops the wheels and takes no step and no reward)",
            )
        )
    for name, p in f["pairs"].items():
        st = p.get("status") or {}
        sim = p.get("simulator") or {}
        counts = st.get("counters") or {}
        counters = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
        if counts.get("link_timeout_stops"):
            # The firmware counts every silence of its host link over the timeout, in any
            # mode: between two commands' connections too, with the robot Idle.
            counters += " (host-link silences over the timeout in any mode, Idle included)"
        link = st.get("link") or {}
        fault_names = st.get("faults", [])
        faults = ", ".join(fault_names) or "none"
        if "log_overwritten" in fault_names and lrn.get("log", {}).get("overwritten_chunks") == 0:
            # Sticky since boot, and the learning log lost nothing: on pair0 the trials run
            # long after that log's pull, and each evaluation's records are pulled (and
            # checked) as it ends, so the ring wrapped in between, over records already pulled.
            faults += " (the ring wrapped during the trials, over records already pulled)"
        facts.append(
            (
                name,
                f"sim seed {p['seed']}; learner 0 steps "
                f"{(st.get('learners') or [{}])[0].get('steps', 'n/a')}; "
                f"faults at the end (sticky) {faults}; "
                f"counters {counters or 'all 0'}; host link frames {link.get('frames', 'n/a')} "
                f"(this connection); simulator ticks {sim.get('ticks', 'n/a')}, frames sent "
                f"{sim.get('frames_sent', 'n/a')}, commands {sim.get('commands_received', 'n/a')}"
                f"; Idle at the end: {p.get('idle', 'n/a')}",
            )
        )
    for k, v in facts:
        lines.append(f"| {k} | {v} |")
    lines.append("")
    return "\n".join(lines)


def write(results: dict, out: Path) -> dict[str, Path]:
    analyse(results)
    figures = {}
    try:
        if results["learners"]:
            figure_5_3(results, out / "fig53.png")
            figures["fig53"] = True
            figures["fig54"] = figure_5_4(results, out / "fig54.png")
            figures["aliasing"] = figure_aliasing(results, out / "aliasing.png")
    except (OSError, ValueError, KeyError) as e:  # a partial run may lack a part
        figures["error"] = str(e)
    md = markdown(results, figures)
    (out / "report.md").write_text(md)
    from markdown_it import MarkdownIt

    # Raw HTML off: text from outside (a scenario's path, a failure's reason) is shown, not
    # run, and the report writes none of its own.
    body = MarkdownIt("commonmark", {"html": False}).enable("table").render(md)
    html = (
        "<!doctype html><html><head><meta charset='utf-8'><title>critter demo report</title>"
        "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;"
        "padding:3px 6px}img{max-width:100%}</style></head><body>" + body + "</body></html>\n"
    )
    (out / "report.html").write_text(html)
    return {"md": out / "report.md", "html": out / "report.html"}
