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
``eval_results.json`` gains ``accumulated_train_seconds``: this run's training time plus the hours behind the
model it started from, so the hours add up across the sessions that fine-tune the shipped model in turn. A run
records those hours when it begins (``init_model`` in its ``eval_results.json``: the start's weight digest and
seconds), since the folder it started from (``pretrained/<name>``) is later replaced by the models it trains; runs
written before that record are followed through ``init_from`` (and exported checkpoints) to the first model that
records its own accumulated total (``sg_stereo/training/accounting.py``). The directory must stay under 30 MB (checked).

The shipped copy names its start (``init_from`` in ``training_config.json`` and in the card) without a machine
path: a start inside the repository, or inside the folder above ``--dest``, is written relative to it
(``pretrained/sg-stereo-synthetic``); any other absolute path (an exported checkpoint kept outside git) must be
named with ``--init-label TEXT`` (e.g. "the seventh 192 px run, step 600"), or nothing is shipped. The copied
``motorcycle.json`` names the shipped folder (``pretrained/<name>``) as its model, not the run folder it scored.

A weight average (a ``scripts/average_models.py`` output: ``config.json``, ``model.safetensors``, ``average.json``)
ships the same way, with the same report options:

    python scripts/ship_model.py outputs/mid --motorcycle-json motorcycle.json --held-out-json held_out_192.json \
        --label pretrained/sg-stereo-synthetic="the model shipped before" --label outputs/run15=run 15 ...

Its card is written here: in place of a run's training section, a table of the averaged models (the name each gets,
its weight, steps, training minutes, seed, learning rate and loss settings) and the runs they come from; its
``eval_results.json`` holds the first held-out set's errors of the average and the training time behind it, each
run counted once (a run and its exported steps are one run) and the start they share once. Every averaged model must
still exist with its ``config.json`` and ``eval_results.json``; one outside the repository needs a ``--label``.
``average.json`` is shipped with the models under those names; ``--command`` is then the fine-tunes' training
command (the table gives each one's loss settings and seed), and ``--init-label`` does not apply.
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

from sg_stereo.inference.predictor import format_input_scale  # noqa: E402
from sg_stereo.pretrained import DEFAULT_MODEL_NAME  # noqa: E402
from sg_stereo.training import accounting  # noqa: E402

FILES = ("config.json", "model.safetensors", "README.md", "training_config.json", "eval_results.json")
#: what a ``scripts/average_models.py`` output holds
AVERAGE_FILES = ("config.json", "model.safetensors", "average.json")
LIMIT_BYTES = 30 * 2**20
#: the training command a run's card quotes unless ``--command`` names another
RUN_COMMAND = "python scripts/train.py --config configs/cpu_recipe_gwcnet-g.yaml"


def _wall_seconds(model: Path) -> Optional[float]:
    """The wall time of the run whose log ``model`` holds (its last ``end`` record), ``None`` without one (an
    exported step's log stops before the run's end)."""
    log = model / "logs" / "train_log.jsonl"
    records = [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.is_file() else []
    ends = [r for r in records if r.get("event") == "end"]
    return ends[-1].get("wall_seconds") if ends else None


def training_section(run: Path, command: str, provenance: Optional[str] = None) -> str:
    results = json.loads((run / "eval_results.json").read_text())
    wall = _wall_seconds(run)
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


def training_contributions(model: Path, seen: frozenset = frozenset(), root: Path = REPO) -> dict:
    """The training seconds behind ``model``, by run and start (:func:`sg_stereo.training.accounting.training_contributions`;
    a relative ``init_from`` of a model written before runs recorded their start is read against the working
    directory, else ``root``)."""
    return accounting.training_contributions(model, seen, root)


def _init_seconds(model: Path, seen: frozenset = frozenset()) -> float:
    """Training seconds behind the model that ``model``'s run started from (its ``init_model`` record, else its
    ``init_from``), 0 without one."""
    return sum(accounting.start_contributions(model, seen, REPO).values())


def accumulated_seconds(run: Path) -> tuple[float, float]:
    """``(this run's training seconds, the same plus every ancestor's)``: the ancestors are followed through
    ``training_config.json``'s ``init_from`` until one records ``accumulated_train_seconds``."""
    own = float(json.loads((run / "eval_results.json").read_text()).get("train_seconds") or 0.0)
    return own, own + _init_seconds(run, frozenset({run.resolve()}))


def _same_weights(model: Path, out: Path) -> bool:
    """Whether the shipped folder ``out`` already holds ``model``'s weights, byte for byte."""
    shipped = out / "model.safetensors"
    return shipped.is_file() and filecmp.cmp(model / "model.safetensors", shipped, shallow=False)


def _reshipped_total(run: Path, out: Path) -> Optional[float]:
    """The accumulated seconds that ``out`` (the shipped folder) records when it already holds ``run``'s weights
    (the same run shipped again, e.g. with a corrected card), else ``None``. Without this, the run's own time would
    be counted twice: its ``init_from`` chain leads back to that very folder."""
    results = out / "eval_results.json"
    if not (results.is_file() and _same_weights(run, out)):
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
    options = [f"--{name.replace('_', '-')} {format_input_scale(report[name])}" for name in ("scale", "input_scale", "threads", "repeats")
               if report.get(name, defaults[name]) != defaults[name]]
    if "ours-bf16" in report["methods"]:
        options.append("--bf16")
    if "sgbm-untuned" in report["methods"]:
        options.append("--untuned-sgbm")
    if report.get("lr_check"):
        options.append("--lr-check")
    return " ".join(["python benchmarks/middlebury_motorcycle.py"] + options)


def motorcycle_section(report: dict, candidates: Optional[int] = None, also: tuple[dict, ...] = ()) -> str:
    """The Motorcycle table of ``report``; each report in ``also`` (the same model run with another predictor option,
    e.g. ``--input-scale``) adds a row of its own, named by the options that differ."""
    rows = ["| method | EPE (px) | bad-1 (%) | bad-2 (%) | bad-3 (%) | D1 (%) | time (s) |", "|---|---|---|---|---|---|---|"]
    for name, r in report["methods"].items():
        label = {"ours": "this model (float32)", "ours-bf16": "this model (bfloat16)",
                 "sgbm": "OpenCV SGBM (3-way), tuned on this pair",
                 "sgbm-untuned": "OpenCV SGBM (3-way), one setting for all pairs"}.get(name, name)
        rows.append(f"| {label} | {r['epe']:.2f} | {r['bad1']:.2f} | {r['bad2']:.2f} | {r['bad3']:.2f} | {r['d1']:.2f} | {r['time_s']:.2f} |")
        if name == "ours":
            for extra in also:
                e = extra["methods"]["ours"]
                option = ", ".join(f"{k} {format_input_scale(extra.get(k, 1.0))}" for k in ("scale", "input_scale")
                                   if extra.get(k, 1.0) != report.get(k, 1.0))
                rows.append(f"| this model (float32), {option} | {e['epe']:.2f} | {e['bad1']:.2f} | {e['bad2']:.2f} | "
                            f"{e['bad3']:.2f} | {e['d1']:.2f} | {e['time_s']:.2f} |")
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
                 "synthetic held-out sets." + (" The rows with an option are the same model run with that predictor "
                                               "option, after it was chosen." if also else ""), ""]
    bf16 = report["methods"].get("ours-bf16")
    if bf16:
        text += [f"bfloat16 moves the disparities by {bf16['mean_abs_diff_to_fp32']:.3f} px on average "
                 f"(max {bf16['max_abs_diff_to_fp32']:.2f} px) against float32; native bf16 on this CPU: {bf16['native_bf16']}.", ""]
    return "\n".join(text)


def portable_name(path: Optional[str], dest: Path) -> Optional[str]:
    """``path`` as the shipped copy may name it: a relative path or a Hub id as it is; an absolute path inside the
    repository or inside the folder above ``dest``, relative to that folder; ``None`` for any other absolute path
    (a machine path the card must not carry)."""
    if not path or not Path(path).is_absolute():
        return path
    resolved = Path(path).resolve()
    for root in (REPO, dest.resolve().parent):
        try:
            return resolved.relative_to(root.resolve()).as_posix()
        except ValueError:
            continue
    return None


def portable_init(init_from: Optional[str], dest: Path, label: Optional[str] = None) -> Optional[str]:
    """How the shipped copy names the model its run started from: ``label`` if given, else :func:`portable_name`.
    Raises ``ValueError`` for an absolute path outside the repository."""
    if label:
        return label
    name = portable_name(init_from, dest)
    if init_from and name is None:
        raise ValueError(f"the run started from {init_from}, outside the repository: name that start with --init-label TEXT "
                         "(the shipped card and training_config.json must not carry a machine path)")
    return name


def read_average(avg: Path, labels: dict[str, str], dest: Path) -> dict:
    """What the card says of a ``scripts/average_models.py`` output: each averaged model (its name in the card, its
    weight, steps, training seconds, seed, learning rate and loss settings) and the training time behind them all.

    Every averaged model must still exist with its ``config.json`` and ``eval_results.json``, and be named without a
    machine path (``--label PATH=TEXT`` where it lies outside the repository); ``ValueError`` otherwise. The time
    counts each training run once (a run and its exported step are one run) and the start they share once."""
    record = json.loads((avg / "average.json").read_text())
    models, weights = record.get("models") or [], record.get("weights") or []
    if not models or len(models) != len(weights):
        raise ValueError(f"{avg / 'average.json'} names {len(models)} models and {len(weights)} weights")
    root = dest.resolve().parent
    ingredients = []
    for path, weight in zip(models, weights):
        model = accounting.resolve_model_path(path, root)
        for f in ("config.json", "eval_results.json"):
            if not (model / f).is_file():
                raise ValueError(f"the averaged model {path} has no {f}: its training time and settings cannot be stated")
        name = labels.get(path.rstrip("/")) or labels.get(str(model.resolve())) or portable_name(path, dest)
        if name is None:
            raise ValueError(f"the averaged model {path} lies outside the repository: name it with --label {path}=TEXT "
                             "(the shipped card must not carry a machine path)")
        results = json.loads((model / "eval_results.json").read_text())
        cfg = model / "training_config.json"
        training = json.loads(cfg.read_text()) if cfg.is_file() else {}
        ingredients.append({"name": name, "weight": float(weight), "model": model,
                            "accumulated": results.get("accumulated_train_seconds"), "step": results.get("step"),
                            "seconds": float(results.get("train_seconds") or 0.0), "seed": training.get("seed"),
                            "lr": training.get("lr"), "config": json.loads((model / "config.json").read_text())})
    contributions = accounting.merge(*(training_contributions(i["model"], root=root) for i in ingredients))
    runs: dict = {}  # each run's longest-trained model: the run's own folder where it is averaged too
    for i in ingredients:
        if i["accumulated"] is None:
            key = accounting.run_key(i["model"])
            if key not in runs or i["seconds"] > runs[key]["seconds"]:
                runs[key] = i
    walls = [_wall_seconds(i["model"]) for i in runs.values()]
    return {"record": record, "ingredients": ingredients, "runs": len(runs),
            "own": sum(contributions.get(r, 0.0) for r in runs), "total": sum(contributions.values()),
            "wall": sum(walls) if walls and None not in walls else None}


def _loss_cells(config: dict) -> list[str]:
    capped = config.get("final_capped_weight") or 0.0
    return [f"{config.get('disparity_weight') or 0.0:g}",
            f"{capped:g} (cap {config.get('final_capped_truncation', 8.0):g} px)" if capped else "off",
            config.get("refinement") or "none"]


def average_section(average: dict, provenance: Optional[str] = None, command: Optional[str] = None) -> str:
    """The card's "How this model was made" for an average: the command, one row per averaged model, the training
    command of the fine-tunes (``command``), ``provenance``, and the runs' time."""
    ingredients = average["ingredients"]
    lines = ["## How this model was made", "",
             "A weight average of models fine-tuned from one start, not a training run of its own:", "",
             "    python scripts/average_models.py OUT MODEL... --weights W...", "",
             "with the models and weights of the table, in its order: every floating-point weight and buffer is their "
             "weighted mean, taken in float64; the config and BatchNorm's step counts are the first model's."]
    left_out = average["record"].get("left_out") or []
    if left_out:
        lines[-1] += (f" Weights that only the other models have ({', '.join(left_out)}) were left out, so this model "
                      "has none of them.")
    lines += ["", "| model | weight | steps | training (min) | seed | peak lr | disparity weight | capped final term | "
              "refinement |", "|---|---|---|---|---|---|---|---|---|"]
    for i in ingredients:
        if i["accumulated"] is not None:
            steps, minutes, seed, lr = "-", f"{i['accumulated'] / 3600:.2f} h accumulated", "-", "-"
        else:
            steps, minutes = str(i["step"]), f"{i['seconds'] / 60:.1f}"
            seed, lr = str(i["seed"]) if i["seed"] is not None else "-", f"{i['lr']:g}" if i["lr"] else "-"
        lines.append(f"| {i['name']} | {i['weight']:.3f} | {steps} | {minutes} | {seed} | {lr} | "
                     + " | ".join(_loss_cells(i["config"])) + " |")
    lines.append("")
    if command:
        lines += ["The fine-tuned models were trained with", "", f"    {command}", ""]
    if provenance:
        lines += [provenance.strip(), ""]
    trained = sum(1 for i in ingredients if i["accumulated"] is None)
    wall = (f", {average['wall'] / 60:.1f} min wall time in all (set generation and evaluations included)" if average["wall"]
            else " (wall time not recorded: a run logs it when it ends, and a model averaged here was exported from a "
            "checkpoint before that)")
    lines += [f"The {trained} fine-tuned models come from {average['runs']} training run{'s' if average['runs'] != 1 else ''}: "
              f"{average['own'] / 60:.1f} min of optimiser steps{wall}, on 2 CPU cores.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="the output_dir of a scripts/train.py run, or a scripts/average_models.py output")
    p.add_argument("--motorcycle-json", type=Path, required=True, help="benchmarks/middlebury_motorcycle.py --json output")
    p.add_argument("--command", default=None,
                   help=f"the training command quoted in the card (default for a run: {RUN_COMMAND}; for an average: "
                        "the fine-tunes' command, quoted only when given)")
    p.add_argument("--name", default=DEFAULT_MODEL_NAME, help=f"directory name under pretrained/ (default {DEFAULT_MODEL_NAME})")
    p.add_argument("--dest", type=Path, default=REPO / "pretrained")
    p.add_argument("--held-out-json", type=Path, action="append", default=[],
                   help="benchmarks/held_out_by_range.py --json output (repeat for several held-out sets)")
    p.add_argument("--label", action="append", default=[], metavar="MODEL=TEXT",
                   help="rename MODEL's rows in the held-out and speed tables, and an averaged model in the card (repeatable)")
    p.add_argument("--provenance", default=None, help="a paragraph under the training command: what the run started from")
    p.add_argument("--selection", default=None,
                   help="how the checkpoint was chosen on the held-out sets: a text, or the path of a text file")
    p.add_argument("--motorcycle-candidates", type=int, default=None,
                   help="how many candidate models of this line have been scored on Motorcycle (stated in the card)")
    p.add_argument("--motorcycle-also-json", type=Path, action="append", default=[],
                   help="a further benchmarks/middlebury_motorcycle.py --json output of the same model with another "
                        "--scale or --input-scale (repeatable): one more row each")
    p.add_argument("--speed-json", type=Path, default=None, help="benchmarks/default_model_speed.py --json output")
    p.add_argument("--init-label", default=None,
                   help="how the card names the model the run started from, in place of its init_from path (needed "
                        "when that path lies outside the repository)")
    args = p.parse_args(argv)
    for extra in (*args.held_out_json, *args.motorcycle_also_json, args.speed_json, args.motorcycle_json):
        if extra is not None and not extra.is_file():
            print(f"error: no file {extra}", file=sys.stderr)
            return 2
    main_report = json.loads(args.motorcycle_json.read_text())
    args.also_reports = [json.loads(path.read_text()) for path in args.motorcycle_also_json]
    for path, extra in zip(args.motorcycle_also_json, args.also_reports):
        if extra.get("model") != main_report.get("model"):
            print(f"error: {path} scored {extra.get('model')}, not {main_report.get('model')} (--motorcycle-json's model)",
                  file=sys.stderr)
            return 2
        if all(extra.get(k, 1.0) == main_report.get(k, 1.0) for k in ("scale", "input_scale")):
            print(f"error: {path} has the same --scale and --input-scale as --motorcycle-json: not another option",
                  file=sys.stderr)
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
    if (args.run / "average.json").is_file():
        return ship_average(args, labels, selection)
    missing = [f for f in FILES + ("logs/train_log.jsonl",) if not (args.run / f).is_file()]
    if missing:
        print(f"error: {args.run} lacks {', '.join(missing)} (not a finished scripts/train.py run, nor a "
              "scripts/average_models.py output)", file=sys.stderr)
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
    made = [training_section(args.run, args.command or RUN_COMMAND, args.provenance),
            f"Training accumulated: {total / 3600:.2f} h of optimiser steps on 2 CPU cores ({own / 3600:.2f} h in this run, "
            f"the rest in the runs it was fine-tuned from).\n"]
    (out / "README.md").write_text((out / "README.md").read_text().rstrip() + "\n\n"
                                   + "\n".join(made + report_sections(args, labels, selection, report)))
    return finish(out, report, args.dest)


def report_sections(args, labels: dict[str, str], selection: Optional[str], report: dict) -> list[str]:
    """The card sections after "How this model was made": held-out sets, selection, Motorcycle, speed."""
    sections = [held_out_section(json.loads(path.read_text()), labels, first=i == 0)
                for i, path in enumerate(args.held_out_json)]
    if selection:
        sections.append(selection.rstrip() + "\n")
    sections.append(motorcycle_section(report, args.motorcycle_candidates, tuple(args.also_reports)))
    if args.speed_json is not None:
        sections.append(speed_section(json.loads(args.speed_json.read_text()), labels))
    return sections


def finish(out: Path, report: dict, dest: Path) -> int:
    """Write the shipped ``motorcycle.json`` (naming the shipped folder, not the folder scored) and check the size."""
    shipped_report = dict(report, model=portable_name(str(out.resolve()), dest)) if "model" in report else report
    (out / "motorcycle.json").write_text(json.dumps(shipped_report, indent=2) + "\n")
    size = sum(f.stat().st_size for f in out.iterdir())
    if size > LIMIT_BYTES:
        print(f"error: {out} holds {size / 2**20:.1f} MB, over the 30 MB limit", file=sys.stderr)
        return 1
    print(f"wrote {out} ({size / 2**20:.1f} MB)")
    return 0


def _held_out_row(path: Path, model: Path) -> Optional[dict]:
    """The overall errors of ``model`` in one ``held_out_by_range.py`` report, ``None`` if it was not scored there."""
    for row in json.loads(path.read_text())["rows"]:
        if Path(row["model"]).resolve() == model.resolve():
            return row["all"]
    return None


def ship_average(args, labels: dict[str, str], selection: Optional[str]) -> int:
    """Ship a ``scripts/average_models.py`` output: its weights and config, a card written here (the averaged models
    and their runs in place of a training section), ``average.json`` with the models' card names, and
    ``eval_results.json`` with the first held-out set's errors and the training time behind the average."""
    from sg_stereo import SGConfig, SGStereoModel
    from sg_stereo.model_card import render_model_card
    from sg_stereo.modeling_sg import count_parameters

    missing = [f for f in AVERAGE_FILES if not (args.run / f).is_file()]
    if missing:
        print(f"error: {args.run} lacks {', '.join(missing)} (not a scripts/average_models.py output)", file=sys.stderr)
        return 2
    try:
        average = read_average(args.run, labels, args.dest)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    report = json.loads(args.motorcycle_json.read_text())
    out = args.dest / args.name
    if _same_weights(args.run, out) and any(i["model"].resolve() == out.resolve() for i in average["ingredients"]):
        print(f"error: {out} already holds this average, and it is one of the averaged models: its card and hours "
              "would describe the average as its own ingredient; to ship the card again, point average.json's entry "
              "at a copy of the model it first averaged", file=sys.stderr)
        return 2
    reshipped = _reshipped_total(args.run, out)  # read before the old copy (an averaged model, often) is replaced
    total = average["total"] if reshipped is None else reshipped
    metrics = _held_out_row(args.held_out_json[0], args.run) if args.held_out_json else None
    model = SGStereoModel.from_pretrained(args.run)
    names = [i["name"] for i in average["ingredients"]]
    summary = (f"A weight average of {len(names)} models that share one start (`scripts/average_models.py`); the "
               "supervision table below is the first model's, and the table under \"How this model was made\" gives "
               "each model's own.")
    card = render_model_card(
        SGConfig.from_pretrained(args.run), model_name=args.name, repo_id=portable_name(str(out.resolve()), args.dest),
        metrics=metrics, dataset="synthetic", eval_split="test", summary=summary, average=True,
        num_parameters=count_parameters(model), inference_parameters=count_parameters(model, inference_only=True))
    own = average["own"]
    made = [average_section(average, args.provenance, args.command),
            f"Training accumulated: {total / 3600:.2f} h of optimiser steps on 2 CPU cores ({own / 3600:.2f} h in the runs "
            "averaged here, the rest in the models they were fine-tuned from).\n"]
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for f in ("config.json", "model.safetensors"):
        shutil.copy2(args.run / f, out / f)
    record = dict(average["record"], models=names)
    (out / "average.json").write_text(json.dumps(record, indent=2) + "\n")
    results = {"average": record, "dataset": "synthetic", "metrics": metrics, "train_seconds": round(own, 2),
               "accumulated_train_seconds": round(total, 2)}
    (out / "eval_results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "README.md").write_text(str(card).rstrip() + "\n\n" + "\n".join(made + report_sections(args, labels, selection, report)))
    return finish(out, report, args.dest)


if __name__ == "__main__":
    raise SystemExit(main())
