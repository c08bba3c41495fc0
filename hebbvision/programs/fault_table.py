"""The eye-fault experiment's tables and figure (``hebbvision-fault-table``), from the evaluations that
``reproduce/faults.sh`` writes (see ``hebbvision.evaluation.faults``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from PIL import Image

from ..evaluation.faults import arms_from_summaries, fault_figure, fault_table, lighting_table
from ..runs.rundir import atomic_write_text
from ..runs.tensorboard import figure_image
from .table import TableError

__all__ = ["main", "tables"]


def _summaries(runs: Path) -> dict[str, dict]:
    """eval-* directory name -> its summary.json (TableError when there are none or one is unreadable)."""
    paths = sorted(runs.glob("eval-*/summary.json"))
    if not paths:
        raise TableError(f"{runs}: no eval-*/summary.json (run reproduce/faults.sh first)")
    out = {}
    for path in paths:
        try:
            out[path.parent.name] = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise TableError(f"{path}: not a readable summary.json of hebbvision-eval ({err})") from None
    return out


def tables(runs: Path, figure: Path | None = None) -> str:
    """The fault table and the lighting table of the evaluations under ``runs`` (and the figure)."""
    try:
        arms = arms_from_summaries(_summaries(runs))
        text = "### Eye faults\n\n" + fault_table(arms)
        text += "\n\n### Lighting\n\n" + lighting_table(arms)
        if figure is not None:
            figure.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(figure_image(fault_figure(arms))).save(figure)
            print(f"figure: {figure}", file=sys.stderr)
    except KeyError as err:
        message = f"a summary lacks the key {err}: pass the evaluations of reproduce/faults.sh"
        raise TableError(message) from None
    except ValueError as err:
        raise TableError(str(err)) from None
    return text


def main(argv: list[str] | None = None) -> int:
    """Print (and write) the eye-fault experiment's tables (``--help`` for the arguments)."""
    parser = argparse.ArgumentParser(prog="hebbvision-fault-table", description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("runs/faults"), help="reproduce/faults.sh's runs")
    parser.add_argument("--figure", type=Path, help="also draw success against fault level here (PNG)")
    parser.add_argument("--out", type=Path, help="also write the tables here (Markdown)")
    args = parser.parse_args(argv)
    text = tables(args.runs, args.figure)
    if args.out is not None:
        atomic_write_text(args.out, text + "\n")
    print(text)
    return 0
