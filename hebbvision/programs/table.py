"""The results-table program (``hebbvision-table``): the Markdown table of eval summaries, merged per
world (see ``hebbvision.evaluation.table``), and optionally their merged region-of-attraction figures."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from PIL import Image

from ..evaluation.figures import in_figure_order, roa_figure
from ..evaluation.table import markdown_table, merged_success_rates
from ..runs.tensorboard import figure_image

__all__ = ["TableError", "main"]


class TableError(ValueError):
    """Summaries that cannot make one table; the message says which file and why."""


@dataclass
class TableOptions:
    """Arguments of hebbvision-table."""

    summaries: list[Path]
    """summary.json files of hebbvision-eval."""
    threshold: float = 0.5
    """Success rate a level needs to count as inside the basin."""
    figures: Path | None = None
    """Also draw DIR/<world>_region_of_attraction.png of the merged controllers."""


def _draw(worlds: dict[str, dict], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for world, stats in worlds.items():
        path = out / f"{world}_region_of_attraction.png"
        figure = roa_figure(in_figure_order(stats), f"{world}: region of attraction")
        Image.fromarray(figure_image(figure)).save(path)
        print(f"figure: {path}", file=sys.stderr)


def table(options: TableOptions) -> str:
    """The table of ``options.summaries`` (and the figures if asked); TableError on unusable summaries."""
    loaded = []
    for path in options.summaries:
        try:
            loaded.append(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as err:
            raise TableError(f"{path}: not a readable summary.json of hebbvision-eval ({err})") from None
    try:
        text = markdown_table(loaded, options.threshold)
        if options.figures is not None:
            _draw(merged_success_rates(loaded), Path(options.figures))
    except KeyError as err:
        message = f"a summary lacks the key {err}: pass summary.json files of hebbvision-eval"
        raise TableError(message) from None
    except ValueError as err:
        raise TableError(str(err)) from None
    return text


def main(argv: list[str] | None = None) -> int:
    """Print the results table of hebbvision-eval summaries (``--help`` for the arguments)."""
    parser = argparse.ArgumentParser(prog="hebbvision-table", description=__doc__.split("\n")[0])
    parser.add_argument("summaries", nargs="+", type=Path, help="summary.json files of hebbvision-eval")
    parser.add_argument("--threshold", type=float, default=0.5, help="success rate inside the basin")
    parser.add_argument("--figures", type=Path, help="also draw DIR/<world>_region_of_attraction.png")
    print(table(TableOptions(**vars(parser.parse_args(argv)))))
    return 0
