"""Figures rendered in memory and their atomic writing, without matplotlib (the study's
main process writes what its background process rendered, :mod:`kneepin.study.figures`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from kneepin.io.output import atomic_path


@dataclass(frozen=True)
class RenderedFigure:
    """A figure rendered in memory: its file name stem and the bytes of each format."""

    name: str
    data: dict[str, bytes]  # "png" (always first) and "svg" when asked for


def write_figure(figure: RenderedFigure, folder: Path) -> Path:
    """Write a rendered figure's files into ``folder`` atomically; the PNG path."""
    folder.mkdir(parents=True, exist_ok=True)
    for ext, data in figure.data.items():  # temporary names, renamed into place
        with atomic_path(folder / f"{figure.name}.{ext}") as temp:
            temp.write_bytes(data)
    return folder / f"{figure.name}.png"
