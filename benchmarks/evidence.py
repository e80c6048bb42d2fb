"""The table of issue 21 ("One model of evidence"): how a false-positive rule holds up against the
paper's rule, on the scenes it was tuned on and on homes nobody tuned on.

    .venv/bin/python benchmarks/evidence.py [--sets tuning,validation] [--episodes 20] [--seed 9]
        [--set GROUP.KEY=VALUE ...] [--scene-set NAME=DIR[,DIR...]] [--workers N] [--work out/evidence]
        [--old-rule CODE_DIR] [--declare F ...]

Protocol (the issue's): ``avdb`` over the present instances with a seeded sample of
``--episodes`` starts per scene (seed 9), method ``pomp``, the success set derived with
``success_rule.max_centre_offset=0.5`` (set explicitly, so the table keeps its protocol whatever
the default), the paper's counts noise (``--sweep``: exactly round(r N) of a target's N boxes
missed, or round(r N) other boxes relabelled as it). The *rule* is today's defaults plus the
``--set`` options; the *paper rule* is the same with ``evidence.enabled=false`` (the
first detection ends the search). Two ``pomp-eval`` runs per scene set, the same arguments for
every set but the bundles:

    rule:   pomp-eval BUNDLES --protocol avdb --methods pomp --episodes N --seed 9 \\
              --sweep missing,false-positive --set sweep.ratios=[0,0.4,0.8] \\
              --set success_rule.max_centre_offset=0.5 [--set ...] --no-rrd -o WORK/SET/rule
    paper:  the same with --sweep missing --set sweep.ratios=[0,0.8] \\
              --set evidence.enabled=false -o WORK/SET/paper

Columns (SR: success rate; APL: moves over successes; both per scene, then the unweighted mean
over the set's scenes, as pomp-eval's "Avg." and the issue's table; the JSON line also has them
pooled over the set's episodes, ``sr_pooled`` and ``apl_pooled``): clean SR, SR at 40 % and 80 %
false positives (and their ratio to clean), at 80 % misses SR / APL of the rule against the paper
rule (and the APL change), and the clean SR / APL of both rules.

Rows per scene set: the rule (today's code); with ``--old-rule CODE_DIR``, the same rule runs of
another checkout of this repository (``git worktree add DIR 8250954`` is the counting rule before
the evidence rule, whose paper rule is the same code path), run as a subprocess with that tree on
``PYTHONPATH``; with ``--declare F`` (repeatable), the rule when every detector declares F times
its true rates (``noisy:declare=F``: a mis-specified detector model), against the same paper rule.

Scene sets: ``tuning`` is Home_001_2 from ``POMP_AVD_ROOT`` (default ../shared/avd), the scene
the rules were tuned on; ``validation`` is every scene folder of ../shared/avd-validation
(``POMP_AVD_VALIDATION_ROOT``, default ``avd-validation`` beside ``POMP_AVD_ROOT``; read its
README: validation only, never tuned on); ``--scene-set NAME=DIR[,DIR...]`` adds a set of scene
folders or map bundles (then only the sets named in ``--sets``, default the added ones, run).
Scene folders get their pose-graph bundles built once under ``--work``. Where a set's data is
absent (a checkout with no ../shared), the script says which folder it looked for and exits with
status 2: it does not stand a synthetic scene in for real homes, whose figures it would then print
under their names. It prints the Markdown table, then one JSON line (the last line).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TUNING_SCENES = ("Home_001_2",)
RULE_SWEEP = ("missing,false-positive", "[0,0.4,0.8]")
PAPER_SWEEP = ("missing", "[0,0.8]")
PROTOCOL_SETS = ("success_rule.max_centre_offset=0.5",)
PAPER_SETS = ("evidence.enabled=false",)


class MissingData(Exception):
    """A scene set's folder is not there."""


@dataclass(frozen=True)
class SceneSet:
    name: str
    paths: tuple[Path, ...]
    description: str


def validation_root() -> Path:
    from mapping.datasets import default_avd_root

    env = os.environ.get("POMP_AVD_VALIDATION_ROOT")
    return Path(env) if env else default_avd_root().parent / "avd-validation"


def builtin_set(name: str) -> SceneSet:
    """``tuning`` or ``validation`` (the module docstring); `MissingData` naming the folder looked for."""
    from mapping.datasets import default_avd_root

    if name == "tuning":
        root = default_avd_root()
        paths = tuple(root / s for s in TUNING_SCENES)
        if not all((p / "annotations.json").is_file() for p in paths):
            raise MissingData(f"scene set 'tuning' needs {', '.join(TUNING_SCENES)} under {root} (the real AVD metadata; set POMP_AVD_ROOT)")
        return SceneSet(name, paths, f"{', '.join(TUNING_SCENES)}, tuned on")
    if name == "validation":
        root = validation_root()
        paths = tuple(sorted(p for p in root.glob("*") if (p / "annotations.json").is_file())) if root.is_dir() else ()
        if not paths:
            raise MissingData(f"scene set 'validation' needs the validation homes' metadata at {root} (../shared/avd-validation; "
                              "set POMP_AVD_VALIDATION_ROOT)")  # fmt: skip
        return SceneSet(name, paths, f"{root.name}, {len(paths)} homes")
    raise MissingData(f"unknown scene set {name!r}: tuning, validation or one given with --scene-set NAME=DIR[,DIR...]")


def bundle_for(path: Path, work: Path) -> Path:
    """`path` itself if it is a map bundle, else its bundle built once under ``work/bundles``."""
    if (path / "manifest.json").is_file():
        return path
    if not (path / "annotations.json").is_file():
        raise MissingData(f"{path}: neither a map bundle nor an AVD scene folder")
    from pipelines.mapbuild.orchestrator import build_map

    out = work / "bundles" / path.name
    build_map(path, out, rrd=False, progress=False)
    return out


@dataclass(frozen=True)
class Variant:
    """One rule row: its label, the code tree it runs (None: this one) and its detectors' declare factor."""

    label: str
    code: Path | None = None
    declare: float = 1.0

    @property
    def detector(self) -> str:
        """The base detector of its sweep (`pipelines.evaluation.plan.sweep_declare`)."""
        return "gt" if self.declare == 1.0 else f"noisy:declare={self.declare:g}"

    @property
    def folder(self) -> str:
        return {"rule": "rule"}.get(self.label, self.label.replace(" ", "-").replace("×", "x"))


def eval_args(bundles: list[Path], episodes: int, seed: int, workers: int | None, sets: list[str], paper: bool, out: Path,
              detector: str = "gt") -> list[str]:  # fmt: skip
    """The ``pomp-eval`` arguments of one run (the module docstring)."""
    sweep, ratios = PAPER_SWEEP if paper else RULE_SWEEP
    args = [str(b) for b in bundles] + ["--protocol", "avdb", "--methods", "pomp", "--episodes", str(episodes), "--seed", str(seed),
                                        "--sweep", sweep, "--set", f"sweep.ratios={ratios}", "--detector", detector]  # fmt: skip
    for s in list(PROTOCOL_SETS) + sets + (list(PAPER_SETS) if paper else []):
        args += ["--set", s]
    if workers is not None:
        args += ["--workers", str(workers)]
    return args + ["--no-rrd", "--no-progress", "-o", str(out)]


def run_eval(args: list[str], code: Path | None = None) -> None:
    """``pomp-eval ARGS`` in this process (its one-line errors end the script), or with the code
    tree `code` in a subprocess."""
    import click

    from pipelines.cli.eval import command

    print(f"$ {'' if code is None else f'PYTHONPATH={code} '}pomp-eval " + " ".join(args), file=sys.stderr, flush=True)
    if code is not None:
        import subprocess

        main = "import sys; from pipelines.cli.eval import command; command.main(sys.argv[1:], prog_name='pomp-eval')"
        res = subprocess.run([sys.executable, "-c", main, *args], cwd=code, env={**os.environ, "PYTHONPATH": str(code)}, stdout=sys.stderr)
        if res.returncode:
            sys.exit(f"benchmarks/evidence.py: pomp-eval of {code} failed (exit {res.returncode})")
        return
    try:
        with contextlib.redirect_stdout(sys.stderr):  # stdout is the table and the JSON line
            command.main(args, prog_name="pomp-eval", standalone_mode=False)
    except click.ClickException as exc:
        sys.exit(f"benchmarks/evidence.py: pomp-eval failed: {exc.format_message()}")


def point(report: Path, kind: str, ratio: float, seed: int, declare: float = 1.0) -> dict[str, float | int | None]:
    """One sweep point of a report: SR and APL as pomp-eval's ``mean`` (each scene's, then the
    unweighted mean over the scenes: the table's), and pooled over the episodes (``*_pooled``)."""
    from pipelines.evaluation.plan import sweep_detector

    spec = sweep_detector(kind, ratio, seed, declare=declare)
    sel = [r for r in csv.DictReader((report / "episodes.csv").open()) if r["detector"] == spec]
    wins = [int(r["path_length"]) for r in sel if r["success"] == "1"]
    sweep = json.loads((report / "results.json").read_text())["sweep"]
    blocks = [b for b in (sweep if isinstance(sweep, list) else [sweep]) if b["kind"] == kind or ratio == 0.0]
    mean = next(r["mean"]["pomp"] for r in blocks[0]["results"] if r["ratio"] == ratio)
    return {"episodes": len(sel), "sr": mean["sr"], "apl": mean["apl"],
            "sr_pooled": len(wins) / len(sel) if sel else None, "apl_pooled": sum(wins) / len(wins) if wins else None}  # fmt: skip


def measure_set(s: SceneSet, args: argparse.Namespace, variants: list[Variant]) -> list[dict]:
    """The runs of a scene set and its rows of the table (as plain data), one per variant."""
    work = args.work / s.name
    bundles = [bundle_for(p, args.work) for p in s.paths]
    paper = work / "paper"
    run_eval(eval_args(bundles, args.episodes, args.seed, args.workers, list(args.set), True, paper))
    rows = []
    for v in variants:
        out = work / v.folder
        run_eval(eval_args(bundles, args.episodes, args.seed, args.workers, list(args.set), False, out, v.detector), v.code)
        d = v.declare
        rows.append({"set": s.name, "description": s.description, "rule": v.label, "scenes": [p.name for p in s.paths],
                     "episodes_per_scene": args.episodes, "clean": point(out, "missing", 0.0, args.seed, d),
                     "fp40": point(out, "false-positive", 0.4, args.seed, d), "fp80": point(out, "false-positive", 0.8, args.seed, d),
                     "miss80": point(out, "missing", 0.8, args.seed, d), "paper_clean": point(paper, "missing", 0.0, args.seed),
                     "paper_miss80": point(paper, "missing", 0.8, args.seed)})  # fmt: skip
    return rows


def _f(x: float | None, nd: int = 2) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def _ratio(a: float | None, b: float | None) -> str:
    return "" if a is None or not b else f" ({a / b:.2f}×)"


def _change(a: float | None, b: float | None) -> str:
    return "" if a is None or not b else f" ({(a / b - 1) * 100:+.0f} %)"


def markdown(rows: list[dict], rule: list[str]) -> str:
    head = ("| scenes | rule | clean SR | SR at 40 % FP | SR at 80 % FP | misses 80 %: SR / APL, rule vs paper rule | "
            "clean SR / APL, rule vs paper rule |\n|---|---|---|---|---|---|---|")  # fmt: skip
    lines = [f"Rule: {'defaults' if not rule else ' '.join('--set ' + s for s in rule)}; paper rule: evidence.enabled=false.", "", head]
    for r in rows:
        c, f4, f8, m, pc, pm = (r[k] for k in ("clean", "fp40", "fp80", "miss80", "paper_clean", "paper_miss80"))
        lines.append(
            f"| {r['description']} ({r['episodes_per_scene']} per scene, {c['episodes']}) | {r['rule']} | {_f(c['sr'])} | {_f(f4['sr'])}{_ratio(f4['sr'], c['sr'])} | "
            f"{_f(f8['sr'])}{_ratio(f8['sr'], c['sr'])} | {_f(m['sr'])} / {_f(m['apl'], 1)} vs {_f(pm['sr'])} / {_f(pm['apl'], 1)}"
            f"{_change(m['apl'], pm['apl'])} | {_f(c['sr'])} / {_f(c['apl'], 1)} vs {_f(pc['sr'])} / {_f(pc['apl'], 1)} |")
    return "\n".join(lines)


def scene_sets(args: argparse.Namespace) -> list[SceneSet]:
    custom = {}
    for text in args.scene_set:
        name, _, paths = text.partition("=")
        if not name or not paths:
            raise MissingData(f"--scene-set {text!r}: expected NAME=DIR[,DIR...]")
        custom[name] = SceneSet(name, tuple(Path(p) for p in paths.split(",") if p), name)
    names = [n.strip() for n in (args.sets or (",".join(custom) if custom else "tuning,validation")).split(",") if n.strip()]
    return [custom[n] if n in custom else builtin_set(n) for n in names]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=None, help="comma-separated scene sets (default: tuning,validation, or the --scene-set ones)")
    ap.add_argument("--scene-set", action="append", default=[], metavar="NAME=DIR[,DIR...]", help="a scene set of scene folders or bundles")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per scene, a seeded sample (default 20)")
    ap.add_argument("--seed", type=int, default=9, help="seed of the sample, the episodes and the noise (default 9)")
    ap.add_argument("--set", action="append", default=[], metavar="GROUP.KEY=VALUE", help="the rule: settings over today's defaults")
    ap.add_argument("--workers", type=int, default=None, help="parallel episodes (default: pomp-eval's, all cores)")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "evidence", help="bundles and report folders (default out/evidence)")
    ap.add_argument("--old-rule", type=Path, default=None, metavar="CODE_DIR", help="also run the rule of another checkout (the module docstring)")
    ap.add_argument("--declare", type=float, action="append", default=[], metavar="F", help="also run with detectors declaring F x their rates")
    args = ap.parse_args()
    if args.episodes < 1:
        sys.exit("benchmarks/evidence.py: --episodes must be >= 1")
    if args.old_rule is not None and not (args.old_rule / "pipelines" / "cli" / "eval.py").is_file():
        sys.exit(f"benchmarks/evidence.py: --old-rule {args.old_rule}: not a checkout of this repository (no pipelines/cli/eval.py)")
    if any(not 0 < f <= 100 for f in args.declare):
        sys.exit("benchmarks/evidence.py: --declare must lie in (0, 100]")
    variants = [Variant("rule")] + ([Variant("old rule", args.old_rule.resolve())] if args.old_rule else [])
    variants += [Variant(f"declared ×{f:g}", declare=f) for f in args.declare]
    from common.errors import PompError

    try:
        sets = scene_sets(args)
        rows = [row for s in sets for row in measure_set(s, args, variants)]
    except MissingData as exc:
        print(f"benchmarks/evidence.py: {exc}", file=sys.stderr)
        sys.exit(2)
    except PompError as exc:  # a scene that does not build, say
        sys.exit(f"benchmarks/evidence.py: {str(exc).splitlines()[0]}")
    print(markdown(rows, list(args.set)))
    print(json.dumps({"benchmark": "evidence", "seed": args.seed, "episodes_per_scene": args.episodes, "rule": list(args.set), "rows": rows}))


if __name__ == "__main__":
    main()
