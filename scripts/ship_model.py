"""Make a trained run the shipped default model: copy its model directory into ``pretrained/<name>/`` and
add the Middlebury Motorcycle comparison to its model card.

    python benchmarks/middlebury_motorcycle.py --model outputs/sg-stereo-synthetic --repeats 2 --untuned-sgbm \
        --json motorcycle.json
    python scripts/ship_model.py outputs/sg-stereo-synthetic --motorcycle-json motorcycle.json \
        --held-out-json held_out_192.json --held-out-json held_out_96.json --speed-json speed.json \
        --label outputs/sg-stereo-synthetic="this model" --motorcycle-candidates 3 --selection selection.md

Copied: ``config.json``, ``model.safetensors``, ``README.md`` (the card ``scripts/train.py`` wrote),
``training_config.json`` and ``eval_results.json`` -- no checkpoints or logs. The card gains a section with
the benchmark's table (ours, bf16 if measured, and OpenCV SGBM on the same pair) and the held-out curve
of the run; with ``--held-out-json`` (``benchmarks/held_out_by_range.py``, once per held-out set) the held-out
errors by range, with ``--speed-json`` (``benchmarks/default_model_speed.py``) the inference time and memory at
500x741. ``--label MODEL=TEXT`` renames a model's rows in those tables (e.g. a run folder to "this model");
``--provenance`` adds a paragraph under the training command (what the run started from); ``--selection`` (a
text or a file) says how the checkpoint was chosen on the held-out sets, and ``--motorcycle-candidates N`` how
many candidates have been scored on Motorcycle, which the card must state. The Motorcycle section quotes the
benchmark's options as its JSON records them (repeats, scale, threads, bf16, untuned SGBM).
``eval_results.json`` gains ``accumulated_train_seconds``: this run's training time plus that of the
models it started from (``init_from``, followed through exported checkpoints to the first model that
records its own accumulated total), so the hours add up
across the sessions that fine-tune the shipped model in turn. The directory must stay under 30 MB (checked).

The shipped copy names its start (``init_from`` in ``training_config.json`` and in the card) without a machine
path: a start inside the repository, or inside the folder above ``--dest``, is written relative to it
(``pretrained/sg-stereo-synthetic``); any other absolute path (an exported checkpoint kept outside git) must be
named with ``--init-label TEXT`` (e.g. "the seventh 192 px run, step 600"), or nothing is shipped. The copied
``motorcycle.json`` names the shipped folder (``pretrained/<name>``) as its model, not the run folder it scored.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
from pathlib import Path
from typing import Optional

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from sg_stereo.pretrained import DEFAULT_MODEL_NAME  # noqa: E402

FILES = ("config.json", "model.safetensors", "README.md", "training_config.json", "eval_results.json")
LIMIT_BYTES = 30 * 2**20


def training_section(run: Path, command: str, provenance: Optional[str] = None) -> str:
    results = json.loads((run / "eval_results.json").read_text())
    records = [json.loads(line) for line in (run / "logs" / "train_log.jsonl").read_text().splitlines() if line.strip()]
    ends = [r for r in records if r.get("event") == "end"]
    wall = ends[-1]["wall_seconds"] if ends else None
    m, m0 = results["metrics"], results.get("initial_metrics") or {}
    constant = ((results.get("constant_prediction") or {}).get("all")) or {}
    lines = ["## How this model was made", "", f"    {command}", ""]
    if provenance:
        lines += [provenance.strip(), ""]
    lines += [f"{results['step']} optimiser steps, {results.get('train_seconds', 0) / 60:.1f} min of training"
             + (f", {wall / 60:.1f} min wall time in all (set generation and evaluations included)" if wall else "")
             + " on 2 CPU cores.", "",
             "| held-out synthetic pairs | EPE (px) | D1 (%) | bad-3 (%) |", "|---|---|---|---|"]
    if m0:
        lines.append(f"| before training | {m0['epe']:.3f} | {m0['d1']:.2f} | {m0['bad3']:.2f} |")
    lines.append(f"| this model | {m['epe']:.3f} | {m['d1']:.2f} | {m['bad3']:.2f} |")
    if constant:
        lines.append(f"| a constant prediction ({constant['value']:.2f} px, the training median) | {constant['epe']:.3f} | "
                     f"{constant['d1']:.2f} | {constant['bad3']:.2f} |")
    return "\n".join(lines + [""])


def _ancestor_seconds(model: Path, seen: frozenset = frozenset()) -> float:
    """Training seconds in ``model`` (a run folder or an exported / shipped model with an ``eval_results.json``):
    its ``accumulated_train_seconds`` where it records one; else its own ``train_seconds`` plus, followed
    through its ``training_config.json``'s ``init_from``, those of the model it started from (an exported
    checkpoint records only its own run's time). 0 where nothing is recorded."""
    results = model / "eval_results.json"
    if not results.is_file() or model.resolve() in seen:
        return 0.0
    r = json.loads(results.read_text())
    if r.get("accumulated_train_seconds") is not None:
        return float(r["accumulated_train_seconds"])
    return float(r.get("train_seconds") or 0.0) + _init_seconds(model, seen | {model.resolve()})


def _init_seconds(model: Path, seen: frozenset = frozenset()) -> float:
    """Training seconds of the model ``model``'s run started from (its ``init_from``), 0 without one."""
    cfg = model / "training_config.json"
    init = json.loads(cfg.read_text()).get("init_from") if cfg.is_file() else None
    if not init:
        return 0.0
    src = Path(init) if Path(init).is_absolute() else REPO / init
    return _ancestor_seconds(src, seen)


def accumulated_seconds(run: Path) -> tuple[float, float]:
    """``(this run's training seconds, the same plus every ancestor's)``: the ancestors are followed through
    ``training_config.json``'s ``init_from`` until one records ``accumulated_train_seconds``."""
    own = float(json.loads((run / "eval_results.json").read_text()).get("train_seconds") or 0.0)
    return own, own + _init_seconds(run, frozenset({run.resolve()}))


def _reshipped_total(run: Path, out: Path) -> Optional[float]:
    """The accumulated seconds that ``out`` (the shipped folder) records when it already holds ``run``'s weights
    (the same run shipped again, e.g. with a corrected card), else ``None``. Without this, the run's own time would
    be counted twice: its ``init_from`` chain leads back to that very folder."""
    weights, shipped = run / "model.safetensors", out / "model.safetensors"
    results = out / "eval_results.json"
    if not (shipped.is_file() and results.is_file() and filecmp.cmp(weights, shipped, shallow=False)):
        return None
    total = json.loads(results.read_text()).get("accumulated_train_seconds")
    return None if total is None else float(total)


def _label(model: str, labels: dict[str, str]) -> str:
    """``model`` (a path as a benchmark printed it) under its ``--label`` name, trailing slashes ignored."""
    return labels.get(model.rstrip("/"), model)


def held_out_section(report: dict, labels: Optional[dict[str, str]] = None, first: bool = True) -> str:
    """The held-out errors by range of one ``held_out_by_range.py`` report; ``first=False`` for a further set (no
    section title)."""
    labels = labels or {}
    options = f"--recipe {report['recipe']}"
    if report.get("train_pairs") is not None:
        options += f" --train-pairs {report['train_pairs']}"
    if report.get("test_pairs") is not None:
        options += f" --test-pairs {report['test_pairs']}"
    options += f" --mask-max {report['mask_max']:g}"
    lines = (["## Held-out synthetic pairs by range", ""] if first else []) + [
        f"`python benchmarks/held_out_by_range.py {options}`: {report['pairs']} held-out pairs of the "
        f"recipe's generator, every pixel with 0 < gt < {report['mask_max']:g} px scored for every model (a smaller "
        f"range is charged for what it cannot reach); low: gt < 10 px, high: gt >= {report['high_from']:g} px "
        "(the top 10 % of the set's range), mid: the rest; EPE in px, bad-2 in %.", "",
        "| model | range (px) | EPE | bad-2 (%) | bad-3 (%) | low: EPE / bad-2 | mid: EPE / bad-2 | high: EPE / bad-2 |",
        "|---|---|---|---|---|---|---|---|"]
    for r in report["rows"]:
        a, b = r["all"], r["by_range"]
        cells = [f"{b[k]['epe']:.2f} / {b[k]['bad2']:.1f}" if b[k]["pixels"] else "-" for k in ("low", "mid", "high")]
        name = r.get("label") or _label(r["model"], labels)
        lines.append(f"| {_label(name, labels or {})} | {r['max_disp']} | {a['epe']:.2f} | {a['bad2']:.2f} | {a['bad3']:.2f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines + [""])


def speed_section(report: dict, labels: Optional[dict[str, str]] = None) -> str:
    lines = ["## Inference time and memory", "",
             f"`python benchmarks/default_model_speed.py`: Middlebury Motorcycle (500x741), the default predictor in "
             f"float32, {report['threads']} threads, {report['cpu']}; median of the timed calls, each model in its own "
             "process. `reference`: a random-init model of the configuration shipped before (GwcNet-g, range 96 px, d_ext 16).", "",
             "| model | range (px) | time (s) | x reference | peak RSS (GB) |", "|---|---|---|---|---|"]
    for name, r in report["results"].items():
        lines.append(f"| {_label(name, labels or {})} | {r['max_disp']} | {r['median_s']:.2f} | {r['ratio']:.2f} | {r['peak_gb']:.2f} |")
    return "\n".join(lines + [""])


def motorcycle_defaults() -> dict:
    """``benchmarks/middlebury_motorcycle.py``'s own option defaults (read from its parser, not repeated here)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("middlebury_motorcycle", REPO / "benchmarks" / "middlebury_motorcycle.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return vars(module.parse_args([]))


def motorcycle_options(report: dict) -> str:
    """The ``middlebury_motorcycle.py`` options that shaped ``report``: those that differ from the benchmark's
    defaults, and the flags its extra rows imply (paths such as --model and --json left out)."""
    defaults = motorcycle_defaults()
    options = [f"--{name} {report[name]:g}" for name in ("scale", "threads", "repeats")
               if report.get(name, defaults[name]) != defaults[name]]
    if "ours-bf16" in report["methods"]:
        options.append("--bf16")
    if "sgbm-untuned" in report["methods"]:
        options.append("--untuned-sgbm")
    if report.get("lr_check"):
        options.append("--lr-check")
    return " ".join(["python benchmarks/middlebury_motorcycle.py"] + options)


def motorcycle_section(report: dict, candidates: Optional[int] = None) -> str:
    rows = ["| method | EPE (px) | bad-1 (%) | bad-2 (%) | bad-3 (%) | D1 (%) | time (s) |", "|---|---|---|---|---|---|---|"]
    for name, r in report["methods"].items():
        label = {"ours": "this model (float32)", "ours-bf16": "this model (bfloat16)",
                 "sgbm": "OpenCV SGBM (3-way), tuned on this pair",
                 "sgbm-untuned": "OpenCV SGBM (3-way), one setting for all pairs"}.get(name, name)
        rows.append(f"| {label} | {r['epe']:.2f} | {r['bad1']:.2f} | {r['bad2']:.2f} | {r['bad3']:.2f} | {r['d1']:.2f} | {r['time_s']:.2f} |")
    h, w = report["size"]
    text = [
        "## Middlebury Motorcycle against SGBM",
        "",
        f"`{motorcycle_options(report)}` on scikit-image's copy of the Middlebury 2014 Motorcycle pair "
        f"({w}x{h}, all {report['valid_pixels']} pixels with ground truth, {report['threads']} CPU threads, "
        f"{report['device']}). The model never saw a real image; the first SGBM's parameters were tuned on this pair.",
        "",
        *rows,
        "",
    ]
    if candidates is not None:
        text += [f"Motorcycle is the report, never the choice: {candidates} candidate model{'s' if candidates != 1 else ''} "
                 "of this recipe's line (this one included) "
                 f"{'have' if candidates != 1 else 'has'} been scored on it, each once, after it was chosen on the "
                 "synthetic held-out sets.", ""]
    bf16 = report["methods"].get("ours-bf16")
    if bf16:
        text += [f"bfloat16 moves the disparities by {bf16['mean_abs_diff_to_fp32']:.3f} px on average "
                 f"(max {bf16['max_abs_diff_to_fp32']:.2f} px) against float32; native bf16 on this CPU: {bf16['native_bf16']}.", ""]
    return "\n".join(text)


def portable_init(init_from: Optional[str], dest: Path, label: Optional[str] = None) -> Optional[str]:
    """How the shipped copy names the model its run started from: ``label`` if given; a relative path or a Hub
    id as it is; an absolute path inside the repository or inside the folder above ``dest``, relative to that
    folder. Raises ``ValueError`` for any other absolute path (a machine path the card must not carry)."""
    if label:
        return label
    if not init_from or not Path(init_from).is_absolute():
        return init_from
    path = Path(init_from).resolve()
    for root in (REPO, dest.resolve().parent):
        try:
            return path.relative_to(root.resolve()).as_posix()
        except ValueError:
            continue
    raise ValueError(f"the run started from {init_from}, outside the repository: name that start with --init-label TEXT "
                     "(the shipped card and training_config.json must not carry a machine path)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="the output_dir of a scripts/train.py run")
    p.add_argument("--motorcycle-json", type=Path, required=True, help="benchmarks/middlebury_motorcycle.py --json output")
    p.add_argument("--command", default="python scripts/train.py --config configs/cpu_recipe_gwcnet-g.yaml",
                   help="the training command quoted in the card")
    p.add_argument("--name", default=DEFAULT_MODEL_NAME, help=f"directory name under pretrained/ (default {DEFAULT_MODEL_NAME})")
    p.add_argument("--dest", type=Path, default=REPO / "pretrained")
    p.add_argument("--held-out-json", type=Path, action="append", default=[],
                   help="benchmarks/held_out_by_range.py --json output (repeat for several held-out sets)")
    p.add_argument("--label", action="append", default=[], metavar="MODEL=TEXT",
                   help="rename MODEL's rows in the held-out and speed tables (repeatable)")
    p.add_argument("--provenance", default=None, help="a paragraph under the training command: what the run started from")
    p.add_argument("--selection", default=None,
                   help="how the checkpoint was chosen on the held-out sets: a text, or the path of a text file")
    p.add_argument("--motorcycle-candidates", type=int, default=None,
                   help="how many candidate models of this line have been scored on Motorcycle (stated in the card)")
    p.add_argument("--speed-json", type=Path, default=None, help="benchmarks/default_model_speed.py --json output")
    p.add_argument("--init-label", default=None,
                   help="how the card names the model the run started from, in place of its init_from path (needed "
                        "when that path lies outside the repository)")
    args = p.parse_args(argv)
    for extra in (*args.held_out_json, args.speed_json, args.motorcycle_json):
        if extra is not None and not extra.is_file():
            print(f"error: no file {extra}", file=sys.stderr)
            return 2
    labels = {}
    for item in args.label:
        model, sep, text = item.partition("=")
        if not sep or not model or not text:
            print(f"error: --label takes MODEL=TEXT, got {item!r}", file=sys.stderr)
            return 2
        labels[model.rstrip("/")] = text
    if args.motorcycle_candidates is not None and args.motorcycle_candidates < 1:
        print("error: --motorcycle-candidates must be >= 1 (this model is one)", file=sys.stderr)
        return 2
    selection = args.selection
    if selection is not None and Path(selection).is_file():
        selection = Path(selection).read_text().strip()
    missing = [f for f in FILES + ("logs/train_log.jsonl",) if not (args.run / f).is_file()]
    if missing:
        print(f"error: {args.run} lacks {', '.join(missing)} (not a finished scripts/train.py run)", file=sys.stderr)
        return 2
    training = json.loads((args.run / "training_config.json").read_text())
    init_from = training.get("init_from")
    try:
        init_name = portable_init(init_from, args.dest, args.init_label)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    report = json.loads(args.motorcycle_json.read_text())
    out = args.dest / args.name
    own, total = accumulated_seconds(args.run)  # before the old copy (often the run's init_from) is replaced
    reshipped = _reshipped_total(args.run, out)  # the same weights shipped again: the copy already has the total
    if reshipped is not None:
        total = reshipped
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for f in FILES:
        shutil.copy2(args.run / f, out / f)
    if init_from and init_name != init_from:
        training["init_from"] = init_name
        (out / "training_config.json").write_text(json.dumps(training, indent=2) + "\n")
        (out / "README.md").write_text((out / "README.md").read_text().replace(init_from, init_name))
    results = json.loads((out / "eval_results.json").read_text())
    results["accumulated_train_seconds"] = round(total, 2)
    (out / "eval_results.json").write_text(json.dumps(results, indent=2) + "\n")
    sections = [training_section(args.run, args.command, args.provenance),
                f"Training accumulated: {total / 3600:.2f} h of optimiser steps on 2 CPU cores ({own / 3600:.2f} h in this run, "
                f"the rest in the runs it was fine-tuned from).\n"]
    for i, path in enumerate(args.held_out_json):
        sections.append(held_out_section(json.loads(path.read_text()), labels, first=i == 0))
    if selection:
        sections.append(selection.rstrip() + "\n")
    sections.append(motorcycle_section(report, args.motorcycle_candidates))
    if args.speed_json is not None:
        sections.append(speed_section(json.loads(args.speed_json.read_text()), labels))
    card = (out / "README.md").read_text()
    (out / "README.md").write_text(card.rstrip() + "\n\n" + "\n".join(sections))
    # the benchmark ran on the run's folder; the copy says where the scored weights now live
    shipped_report = dict(report, model=portable_init(str(out.resolve()), args.dest)) if "model" in report else report
    (out / "motorcycle.json").write_text(json.dumps(shipped_report, indent=2) + "\n")
    size = sum(f.stat().st_size for f in out.iterdir())
    if size > LIMIT_BYTES:
        print(f"error: {out} holds {size / 2**20:.1f} MB, over the 30 MB limit", file=sys.stderr)
        return 1
    print(f"wrote {out} ({size / 2**20:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
