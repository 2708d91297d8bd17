"""report.pdf: a page of run metadata, then one page per table and one per figure.

Tables are drawn from the same display grids as the Markdown and LaTeX files
(:func:`ia_bench.report.render.sections`), on A4 landscape pages.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from ia_bench.report.render import notes, sections
from ia_bench.report.tables import Result

A4_LANDSCAPE = (11.69, 8.27)
NOTE_LINE = 0.017  # a line of the 8 pt note, in page fractions (8.27 in high)


def metadata_page(metadata: dict[str, str]) -> Figure:
    fig = Figure(figsize=A4_LANDSCAPE)
    fig.text(
        0.06,
        0.92,
        "ia_bench report: Toromanoff et al., CVPR 2020, reproduced on highway-env",
        fontsize=15,
        weight="bold",
    )
    lines = []
    for key, value in metadata.items():
        wrapped = [w for part in value.split("\n") for w in textwrap.wrap(part, 110) or [""]]
        lines += [f"{key + ':':<20}{wrapped[0]}"] + [" " * 20 + w for w in wrapped[1:]]
    fig.text(0.06, 0.86, "\n".join(lines), fontsize=9, family="monospace", va="top")
    return fig


def table_page(result: Result) -> Figure:
    fig = Figure(figsize=A4_LANDSCAPE)
    fig.text(0.03, 0.95, result.table.title, fontsize=13, weight="bold")
    note = textwrap.wrap(notes(result), 160)
    fig.text(0.03, 0.915, "\n".join(note), fontsize=8, va="top")
    shown = sections(result)
    top = 0.9 - NOTE_LINE * len(note)
    line = min(0.032, (top - 0.05) / sum(len(grid) + 3 for _, grid in shown))  # a grid line's height (page fraction)
    for heading, grid in shown:
        height = line * (len(grid) + 1)
        ax = fig.add_axes((0.03, top - height, 0.94, height))
        ax.set_axis_off()
        if heading:
            ax.set_title(heading, fontsize=9, loc="left")
        table = ax.table(
            cellText=grid.to_numpy().astype(str),
            colLabels=[textwrap.fill(c, 18) for c in grid.columns],
            cellLoc="center",
            bbox=(0, 0, 1, 1),
        )
        table.auto_set_font_size(False)
        table.set_fontsize(7)
        table.auto_set_column_width(list(range(len(grid.columns))))
        top -= height + 2 * line
    return fig


def write(path: Path, metadata: dict[str, str], results: list[Result], figures: list[Figure]) -> int:
    """Write the report; returns its number of pages."""
    pages = [metadata_page(metadata)] + [table_page(r) for r in results] + figures
    with PdfPages(path) as pdf:
        for page in pages:
            pdf.savefig(page)
    return len(pages)
