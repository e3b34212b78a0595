"""`asciivla report RUN_DIR`: one self-contained HTML file of a run directory.

The report reads whatever the run directory holds and skips the rest:
- an eval run (`metrics.json`, `episodes.jsonl`): the metric table beside the paper's Stage-20 rows,
  per-regime success bars, and a gallery of episodes (failures first) with animated replays and the
  first step where the policy's action differed from the teacher's for the same state;
- a DAgger run (`stages.json`, per-stage eval subdirectories): stage-wise curves, a stage table, and
  the gallery of the last stage that has episodes;
- a training run (`train_log.jsonl`, or only `loss.png`): the loss curve; `meta.json` as a table;
- with `--before OTHER_EVAL`: the two runs paired on their common (regime, seed) episodes, what changed
  (collisions avoided, other failures fixed, successes lost) and those episodes' replays side by side.
Every image is a base64 data URI, so the file can be mailed or attached as it is.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from tyro.conf import Positional

from ..core.cli_args import parse_args
from ..core.errors import InputError
from ..core.scene import REGIME_NAMES, REGIMES
from . import replay, tables

GALLERY_MAX = 12
CURVE_KEYS = ("reachable.success", "reachable.collision", "unreachable.detect", "unreachable.subtype_acc",
              "macro_success", "reachable.fp_unreachable", "invalid_action_rate")

CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:24px;color:#222;max-width:1500px}
h1{font-size:22px;margin:0 0 4px} h2{font-size:18px;margin:28px 0 8px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:8px 0} td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f2f2f2} td:first-child,th:first-child{text-align:left}
tr.paper td{color:#777;background:#fafafa} tr.run td{font-weight:600}
.muted{color:#777} .row{display:flex;gap:24px;flex-wrap:wrap;align-items:flex-start}
.ep{border:1px solid #ccc;border-radius:6px;padding:8px;margin:10px 0}
.ep.fail{border-left:6px solid #d33} .ep.ok{border-left:6px solid #3a3}
.ep .body{display:flex;gap:14px;align-items:flex-start;margin-top:6px}
.ep img{display:block;flex:0 1 auto;min-width:0;max-width:calc(100% - 300px)}
.ep .side{flex:1 1 280px;min-width:0;overflow-wrap:anywhere} code{background:#f3f3f3;padding:0 3px}
pre.steps{font-size:12px;max-height:220px;overflow:auto;background:#f7f7f7;padding:6px}
"""


# ---- reading a run dir ---------------------------------------------------------------------------

def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _flatten(d, prefix: str = "") -> dict:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        out[prefix[:-1]] = float(d)
    return out


def eval_dirs(run_dir: Path) -> list[Path]:
    """The run dir itself if it is an eval run, else its eval subdirectories (sorted, e.g. per stage)."""
    if (run_dir / "metrics.json").exists() or (run_dir / "episodes.jsonl").exists():
        return [run_dir]
    found = {p.parent for pat in ("*/metrics.json", "*/*/metrics.json") for p in run_dir.glob(pat)}
    return sorted(found, key=lambda p: (len(p.relative_to(run_dir).parts), _natural(str(p))))


def _natural(s: str):
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def load_stages(run_dir: Path) -> list[dict] | None:
    data = _read_json(run_dir / "stages.json")
    if isinstance(data, dict):
        data = data.get("stages", [data])
    if not isinstance(data, list) or not data:
        return None
    return [d for d in data if isinstance(d, dict)]


# ---- figures -------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png_uri(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    _plt().close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _file_uri(path: Path) -> str:
    mime = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg"}.get(path.suffix.lower(), "image/png")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode()


def regime_bars(m: dict) -> str | None:
    regs = [r for r in REGIMES if f"per_regime.{r}.success" in m]
    if not regs:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 2.8))
    vals = [m[f"per_regime.{r}.success"] for r in regs]
    labels = [f"{r}\n(n={int(m.get(f'counts.{r}', 0))})" for r in regs]  # short names: the long ones overlap
    bars = ax.bar(labels, vals, color=["#4a8" if r in ("simple", "complex") else "#58c" for r in regs])
    ax.set_xlabel("green: reachable regimes, blue: unreachable", fontsize=8)
    for b, v in zip(bars, vals):
        ax.text(b.get_x() + b.get_width() / 2, min(v, 100) + 2, f"{v:.0f}%", ha="center", fontsize=9)
    if "macro_success" in m and m["macro_success"] == m["macro_success"]:
        ax.axhline(m["macro_success"], color="#c33", ls="--", lw=1, label=f"macro {m['macro_success']:.1f}%")
        ax.legend(loc="upper left", fontsize=8)
    ax.set_ylim(0, 110)
    ax.set_ylabel("success (%)")
    ax.set_title("per-regime success", fontsize=10)
    ax.tick_params(labelsize=8)
    return _png_uri(fig)


def loss_curves(logs: dict[str, list[dict]]) -> str | None:
    series = {}
    for name, rows in logs.items():
        pts = [(r.get("step", i), r["loss"]) for i, r in enumerate(rows) if isinstance(r.get("loss"), (int, float))]
        if pts:
            series[name] = pts
    if not series:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 2.8))
    for name, pts in series.items():
        xs, ys = zip(*pts)
        ax.plot(xs, ys, lw=1.2, label=name)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if min(y for pts in series.values() for _, y in pts) > 0:
        ax.set_yscale("log")
    ax.set_title("training loss", fontsize=10)
    if len(series) > 1:
        ax.legend(fontsize=7)
    return _png_uri(fig)


def stage_curves(stages: list[dict]) -> tuple[str | None, list[str], list[dict]]:
    """Plot the headline metrics per stage, one line per (split, metric). Returns (uri, keys, flat rows)."""
    flat = [_flatten(s) for s in stages]
    xs = [f.get("stage", i) for i, f in enumerate(flat)]
    keys = sorted({k for f in flat for k in f if any(k == c or k.endswith("." + c) for c in CURVE_KEYS)})
    keys = [k for k in keys if not k.endswith(("invalid_action_rate", "fp_unreachable", "subtype_acc"))] or keys
    if not keys:
        keys = sorted({k for f in flat for k in f if k != "stage"})[:8]
    if not keys:
        return None, [], flat
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    metrics = sorted({k.split(".", 1)[1] if "." in k and k.split(".")[0] in ("train", "test", "val") else k for k in keys})
    colors = {mk: f"C{i % 10}" for i, mk in enumerate(metrics)}
    for k in keys[:12]:
        ys = [f.get(k, math.nan) for f in flat]
        split, _, mk = k.partition(".") if k.split(".")[0] in ("train", "test", "val") else ("", "", k)
        # One colour per metric, one line style per split.
        ax.plot(xs, ys, marker="o", ms=3, lw=1.2, color=colors.get(mk, "k"), ls="--" if split == "train" else "-", label=k)
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("DAgger stage (dashed: train split)")
    ax.set_ylabel("%")
    ax.set_title("stage-wise metrics", fontsize=10)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return _png_uri(fig), keys, flat


# ---- HTML pieces ---------------------------------------------------------------------------------

def metric_table(rows: dict[str, dict]) -> str:
    """The paper's six columns: this run's rows, then the paper's Stage-20 test rows."""
    return tables.html_table(tables.metrics(rows, paper_label="paper (Stage 20): "), "metrics")


def regime_table(m: dict) -> str:
    extra = ""
    if "invalid_action_rate" in m:
        extra = (f"<p class=muted>invalid action rate {tables.fmt(m['invalid_action_rate'])}% of "
                 f"{int(m.get('counts.steps', 0))} outputs</p>")
    return tables.html_table(tables.regimes(m), "regimes") + extra


def shield_table(m: dict) -> str:
    """Per-regime detours and stops of a shielded eval (`asciivla eval --shield`)."""
    return (tables.html_table(tables.shield(m), "regimes")
            + f"<p class=muted>reachable episodes ended by a shield stop: {tables.fmt(m.get('reachable.shield_stop'))}%; "
            "a detour replaces a MOVE whose swept gripper would touch the raster's obstacles by the first waypoint "
            "of a path on the raster, a stop ends the episode with no motion.</p>")


def kv_table(d: dict, limit: int = 40) -> str:
    items = list(_flatten_any(d).items())[:limit]
    return "<table class=meta>" + "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in items) + "</table>"


def _flatten_any(d, prefix: str = "") -> dict[str, str]:
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flatten_any(v, f"{prefix}{k}."))
    else:
        s = json.dumps(d) if not isinstance(d, str) else d
        out[prefix[:-1]] = s if len(s) <= 120 else s[:117] + "..."
    return out


def _intervened(step: dict) -> bool:
    return bool(step.get("shield")) and step["shield"]["kind"] != "pass"


def _shown(step: dict) -> str:
    """A step's action for the raw-output list: a shield stop is no invalid output."""
    if step.get("shield") and step["shield"]["kind"] == "stop":
        return "SHIELD STOP"
    return step.get("action") or "INVALID"


def episode_card(rec: dict, scale: float, fps: float) -> str:
    ok = bool(rec.get("success"))
    title = (f"{html.escape(REGIME_NAMES.get(rec['regime'], rec['regime']))} &middot; seed {rec['seed']} &middot; "
             f"label {html.escape(str(rec.get('label')))} &middot; outcome <b>{html.escape(str(rec.get('outcome')))}</b> "
             f"({'success' if ok else 'failure'}) after {rec.get('n_steps', len(rec.get('steps', [])))} steps")
    try:
        rep = replay.resimulate(rec)
        gif = replay.gif_bytes(replay.frames(rep, scale), fps)
        img = f"<img class=replay alt='replay {rec['regime']} {rec['seed']}' src='data:image/gif;base64,{base64.b64encode(gif).decode()}'>"
        if rep.divergence is None:
            div = "<p>The policy's action matched the teacher's at every step.</p>"
        else:
            k = rep.divergence
            div = (f"<p class=diverge>First divergence from the teacher at <b>step {k}</b>: policy "
                   f"<code>{html.escape(rep.actions[k] or 'INVALID: ' + rep.raws[k][:60])}</code>, teacher "
                   f"<code>{html.escape(str(rep.teacher_actions[k]))}</code> (event {html.escape(rep.events[k])}).</p>")
    except Exception as e:  # an episode from another code version: show the record, not a crash
        img, div = "", f"<p class=muted>replay unavailable: {html.escape(type(e).__name__ + ': ' + str(e))}</p>"
    steps = "\n".join(f"{s.get('t', i):>2}  {s.get('raw', '')!r:<24} -> {_shown(s)}  [{s.get('event')}]"
                      + (f"  teacher {s['teacher']}" if s.get("teacher") else "")
                      + (f"  shield {s['shield']['kind']}: {s['shield']['reason']}" if _intervened(s) else "")
                      for i, s in enumerate(rec.get("steps", [])))
    n_int = sum(_intervened(s) for s in rec.get("steps", []))
    if n_int:
        div += (f"<p class=shield>The shield stepped in {n_int} time{'s' if n_int > 1 else ''}"
                f"{' and stopped the episode' if rec.get('outcome') == 'shield_stop' else ''}.</p>")
    return (f"<div class='ep {'ok' if ok else 'fail'}'><div>{title}</div><div class=body>{img}<div class=side>"
            f"<div class=muted>{html.escape(rec.get('instruction', ''))}</div>{div}"
            f"<details><summary>raw outputs</summary><pre class=steps>{html.escape(steps)}</pre></details></div></div></div>")


# ---- the report ----------------------------------------------------------------------------------

def _metric_sections(run_dir: Path, evals: list[Path]) -> list[str]:
    """The run's own (or each stage's) metric rows beside the paper, the last one's per-regime success
    and, for a shielded run, its interventions."""
    sections, rows, main_m, main_dir = [], {}, None, None
    for d in evals:
        m = _read_json(d / "metrics.json")
        if isinstance(m, dict):
            name = str(m.get("policy", ""))
            rel = str(d.relative_to(run_dir))
            rows[(name or d.name) if d == run_dir else (f"{rel} ({name})" if name else rel)] = m
            main_m, main_dir = m, d
    if rows:
        sections.append("<h2>Metrics beside the paper's Stage-20 test rows</h2>" + metric_table(rows)
                        + "<p class=muted>Percentages except steps; the paper's rows are its Table (Stage 20, test split) "
                        "for comparison, not results of this run.</p>")
    if main_m is not None:
        bars = regime_bars(main_m)
        head = "<h2>Per-regime success" + (f" ({html.escape(str(main_dir.relative_to(run_dir)))})" if main_dir != run_dir else "") + "</h2>"
        sections.append(head + "<div class=row>" + (f"<img alt='per-regime success' src='{bars}'>" if bars else "")
                        + regime_table(main_m) + "</div>")
        if "shield.detours" in main_m:
            sections.append("<h2>Safety shield interventions</h2>" + shield_table(main_m))
    return sections


def _stage_sections(run_dir: Path) -> list[str]:
    """DAgger stage curves and their table (or a stages.png drawn earlier)."""
    stages = load_stages(run_dir)
    png = (run_dir / "stages.png").exists()
    if not stages:
        return [f"<h2>DAgger stages</h2><img alt='stage-wise metrics' src='{_file_uri(run_dir / 'stages.png')}'>"] if png else []
    uri, keys, flat = stage_curves(stages)
    part = "<h2>DAgger stages</h2>"
    if uri:
        part += f"<img alt='stage-wise metrics' src='{uri}'>"
    elif png:
        part += f"<img alt='stage-wise metrics' src='{_file_uri(run_dir / 'stages.png')}'>"
    if keys:
        part += ("<table class=stages><tr><th>stage</th>" + "".join(f"<th>{html.escape(k)}</th>" for k in keys) + "</tr>"
                 + "".join(f"<tr><td>{int(f.get('stage', i))}</td>" + "".join(f"<td>{tables.fmt(f.get(k))}</td>" for k in keys) + "</tr>"
                           for i, f in enumerate(flat)) + "</table>")
    return [part]


def _loss_sections(run_dir: Path) -> list[str]:
    """Training loss: this directory's log, else those of its (stage) subdirectories, else a loss.png."""
    logs = {}
    for p in [run_dir / "train_log.jsonl", *sorted(run_dir.glob("*/train_log.jsonl"), key=lambda p: _natural(str(p)))]:
        if p.exists():
            logs[str(p.parent.relative_to(run_dir)) if p.parent != run_dir else "train"] = replay.read_jsonl(p)
    loss = loss_curves(logs)
    if loss:
        return [f"<h2>Training loss</h2><img alt='loss curve' src='{loss}'>"]
    if (run_dir / "loss.png").exists():
        return [f"<h2>Training loss</h2><img alt='loss curve' src='{_file_uri(run_dir / 'loss.png')}'>"]
    return []


def _consequence_sections(run_dir: Path, meta) -> list[str]:
    """What the simulator said of the training data's actions (the consequence columns of `dagger-collect`,
    counted in each dataset's manifest) and the preference curves of a run with --objective unlikelihood|dpo."""
    from ..data import dataset

    parts = []
    for d in (meta.get("data") or []) if isinstance(meta, dict) else []:
        path = Path(d) if Path(d).is_absolute() or Path(d).exists() else run_dir / d
        try:
            c = dataset.read_manifest(path)["config"].get("consequences")
        except dataset.DataFormatError:
            continue
        if not c:
            continue
        reasons = list(dict.fromkeys([*c["policy"], *c["rejected"]]))
        parts.append(f"<h3>{html.escape(str(d))}: {c['states']} states judged ({c['judge_ms_per_state']} ms each), "
                     f"{c['with_rejected']} with a rejected action</h3><table><tr><th>verdict</th><th>the policy's own "
                     "output</th><th>rejected action of the row</th></tr>"
                     + "".join(f"<tr><td>{html.escape(k)}</td><td>{c['policy'].get(k, 0)}</td><td>{c['rejected'].get(k, 0)}</td></tr>"
                               for k in reasons) + "</table>")
    if (run_dir / "preference.png").exists():
        parts.append(f"<img alt='preference margins' src='{_file_uri(run_dir / 'preference.png')}'>")
    return ["<h2>Consequences: what the simulator said of the actions trained on</h2>" + "".join(parts)] if parts else []


def _gallery_sections(run_dir: Path, evals: list[Path], gallery: int, scale: float, fps: float) -> list[str]:
    """Replays of the last eval directory that has episodes, failures first."""
    ep_dir = next((d for d in reversed(evals) if (d / "episodes.jsonl").exists()), None)
    if ep_dir is None:
        return []
    recs = replay.read_jsonl(ep_dir / "episodes.jsonl")
    chosen = replay.gallery_order(recs)[:gallery]
    n_fail = sum(1 for r in recs if not r.get("success"))
    where = f" ({html.escape(str(ep_dir.relative_to(run_dir)))})" if ep_dir != run_dir else ""
    return [f"<h2>Episodes{where}: {len(chosen)} of {len(recs)} shown, failures first ({n_fail} failed)</h2>"
            "<p class=muted>Each replay: the frame with the policy's path (orange; a colliding move in red) and the "
            "teacher's own path from the same start (cyan, dashed), the ASCII raster the policy saw, and its raw output, "
            "parsed action and the teacher's action for the same state.</p>"
            + "".join(episode_card(r, scale, fps) for r in chosen)]


BEFORE_AFTER = (  # (what changed, test on the (before, after) pair), in the order the replays are shown
    ("collision avoided", lambda b, a: b.get("outcome") == "collision" and a.get("outcome") != "collision"),
    ("failure fixed", lambda b, a: not b.get("success") and a.get("success") and b.get("outcome") != "collision"),
    ("success lost", lambda b, a: b.get("success") and not a.get("success")),
)


def _before_after_sections(run_dir: Path, evals: list[Path], before: Path, pairs: int, scale: float,
                           fps: float) -> list[str]:
    """This run's episodes against `before`'s on their common (regime, seed): how many outcomes changed
    and how, and up to `pairs` of them replayed side by side, collisions avoided first."""
    after_dir = next((d for d in reversed(evals) if (d / "episodes.jsonl").exists()), None)
    if after_dir is None:
        raise InputError(f"{run_dir}: --before needs this run's episodes.jsonl (an eval run)")
    if not (Path(before) / "episodes.jsonl").exists():
        raise InputError(f"--before {before}: no episodes.jsonl there (an `asciivla eval` output directory)")
    from .compare import read_episodes

    keyed = [read_episodes(d) for d in (Path(before), after_dir)]
    common = sorted(set(keyed[0]) & set(keyed[1]))
    if not common:
        raise InputError(f"--before {before}: no (regime, seed) episode in common with {after_dir}: "
                         "evaluate both on the same seeds")
    changed = {name: [k for k in common if test(keyed[0][k], keyed[1][k])] for name, test in BEFORE_AFTER}
    names = [str(m.get("policy", d.name)) if isinstance(m := _read_json(d / "metrics.json"), dict) else d.name
             for d in (Path(before), after_dir)]
    table = ("<table class=beforeafter><tr><th>change</th><th>episodes</th></tr>"
             + "".join(f"<tr><td>{html.escape(n)}</td><td>{len(ks)}</td></tr>" for n, ks in changed.items())
             + f"<tr><td>unchanged outcome</td><td>{sum(keyed[0][k].get('outcome') == keyed[1][k].get('outcome') for k in common)}</td></tr></table>")
    shown = [(n, k) for n, ks in changed.items() for k in ks][:pairs]
    cards = "".join(f"<h3>{html.escape(n)}: {html.escape(REGIME_NAMES.get(k[0], k[0]))}, seed {k[1]}</h3><div class=row>"
                    f"<div><b>before</b> ({html.escape(names[0])}){episode_card(keyed[0][k], scale, fps)}</div>"
                    f"<div><b>after</b> ({html.escape(names[1])}){episode_card(keyed[1][k], scale, fps)}</div></div>"
                    for n, k in shown)
    return [f"<h2>Before and after: {html.escape(names[0])} &rarr; {html.escape(names[1])}, "
            f"{len(common)} common episodes</h2>" + table + cards]


def build_report(run_dir: Path, out: Path | None = None, gallery: int = GALLERY_MAX, scale: float = 0.3,
                 fps: float = 2.0, before: Path | None = None, pairs: int = 4) -> Path:
    """Write one self-contained HTML report of `run_dir` (default `run_dir/report.html`); returns its path.

    Args:
        run_dir: an eval, training or DAgger run directory (anything missing is left out; a directory
            with none of their files is refused with `InputError`, and no page is written).
        out: the HTML file to write.
        gallery: at most this many episodes get a replay (failures first).
        scale: replay frame size relative to the 1920x1080 workspace (0.3: 576x324, raster beside it).
        fps: replay decisions per second.
        before: another eval run over the same seeds (the previous increment): the before/after section.
        pairs: at most this many changed episodes replayed side by side in it.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"no run directory {run_dir}")
    out = Path(out) if out else run_dir / "report.html"
    meta = _read_json(run_dir / "meta.json")
    evals = eval_dirs(run_dir)
    sections = [*_metric_sections(run_dir, evals), *_stage_sections(run_dir), *_loss_sections(run_dir)]
    if before is not None:
        sections += _before_after_sections(run_dir, evals, before, pairs, scale, fps)
    sections += _consequence_sections(run_dir, meta)
    if isinstance(meta, dict):
        sections.append("<h2>Run metadata (meta.json)</h2>" + kv_table(meta))
    sections += _gallery_sections(run_dir, evals, gallery, scale, fps)
    if not sections:
        raise InputError(f"{run_dir}: not an eval, training or DAgger run (no metrics.json, episodes.jsonl, "
                         "stages.json, train_log.jsonl, loss.png or meta.json found)")
    title = f"asciivla report: {run_dir.name}"
    doc = (f"<!doctype html><html><head><meta charset=utf-8><title>{html.escape(title)}</title><style>{CSS}</style></head>"
           f"<body><h1>{html.escape(title)}</h1><div class=muted>{html.escape(str(run_dir.resolve()))}</div>"
           + "".join(sections) + "</body></html>\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(doc)
    return out


@dataclass
class ReportArgs:
    """Write one self-contained HTML report (metrics vs. the paper, curves, episode replays) of a run directory."""

    run_dir: Positional[Path]
    """an eval, training or DAgger run directory"""
    out: Path | None = None
    """HTML file to write (default RUN_DIR/report.html)"""
    gallery: int = GALLERY_MAX
    """at most this many episodes with replays (failures first)"""
    scale: float = 0.3
    """replay frame size relative to the 1920x1080 workspace"""
    fps: float = 2.0
    """replay decisions per second"""
    before: Path | None = None
    """another eval run over the same seeds (e.g. the previous increment's): adds the before/after section,
    the changed outcomes counted and replayed side by side, collisions avoided first"""
    pairs: int = 4
    """with --before: at most this many changed episodes replayed side by side"""


def cli_main(argv: list[str]) -> int:
    a = parse_args(ReportArgs, argv, "report")
    try:
        path = build_report(a.run_dir, a.out, a.gallery, a.scale, a.fps, a.before, a.pairs)
    except (FileNotFoundError, InputError) as e:
        print(f"asciivla report: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0
