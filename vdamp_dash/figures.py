"""PNG figures of the benchmarks and reports: matplotlib without a display, each file written
whole or not at all.

matplotlib is imported on first use (:func:`pyplot`), on its Agg backend: it takes a few tenths
of a second, which the commands that draw nothing should not pay.
"""

from __future__ import annotations

import os
from typing import Any

from vdamp_dash.output_file import replacing, writing

DPI = 110


def out_folder_problem(folder: str) -> str | None:
    """What is wrong with ``--out`` ``folder`` for the figures (``--out F: is a file, not a
    folder``), or None: checked before a long run, not after it."""
    if os.path.exists(folder) and not os.path.isdir(folder):
        return f"--out {folder}: is a file, not a folder"
    return None


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig: Any, path: str, dpi: int = DPI) -> str:
    """Lay ``fig`` out, write it to ``path`` and close it; returns ``path``.

    The file is renamed over ``path`` once complete, so a failure keeps the figure before. A
    missing folder is made. Raises CliError naming ``path`` when it cannot be written.
    """
    plt = pyplot()
    try:
        folder = os.path.dirname(path)
        with writing(path):
            if folder:
                os.makedirs(folder, exist_ok=True)
            fig.tight_layout()
            with replacing(path, binary=True) as fh:
                fig.savefig(fh, dpi=dpi, format="png")
    finally:
        plt.close(fig)
    return path
