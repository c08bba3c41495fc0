"""TensorBoard helpers: figures and eye maps as images, tags grouped train/ eval/ prop9/ perf/ tensors/;
writer threads that fail quietly (``quiet_writer_threads``)."""

from __future__ import annotations

import os
import threading

import matplotlib.pyplot as plt
import numpy as np

from .plotting import eye_figure

__all__ = [
    "eye_image",
    "figure_image",
    "quiet_writer_threads",
    "raised_by_tensorboard",
    "receptive_field_images",
]


def figure_image(fig) -> np.ndarray:
    """A matplotlib figure -> (H, W, 3) uint8 image (the figure is closed)."""
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def eye_image(eye, values, **kwargs) -> np.ndarray:
    """(n,) values on the eye map (cylindrical) -> (H, W, 3) uint8."""
    return figure_image(eye_figure(eye, values, **kwargs))


def receptive_field_images(eye, tensor, ommatidium: int, label: str) -> list[tuple[str, np.ndarray]]:
    """For a control tensor (n, 3, n), dense or sparse COO (a masked law: zero off its mask): the weights
    T[u, k, :] of ommatidium u = ``ommatidium``, for k = x, y, z, drawn on the eye map: which image
    locations move command k when u is bright."""
    out = []
    row = tensor[ommatidium].detach().cpu()  # (3, n); sparse: only this row is made dense
    row = row.to_dense() if row.is_sparse else row
    for k, axis in enumerate("xyz"):
        w = row[k].double()
        m = float(w.abs().max()) or 1.0
        out.append(
            (
                f"tensors/{label}_receptive_field_{axis}",
                eye_image(
                    eye,
                    w,
                    cmap="RdBu_r",
                    vmin=-m,
                    vmax=m,
                    colorbar_label="weight",
                    title=f"{label}[u={ommatidium}, {axis}, :]",
                ),
            )
        )
    return out


def raised_by_tensorboard(err: BaseException) -> bool:
    """Whether ``err`` was raised inside TensorBoard (its writer's OSErrors name no file: the program then
    names the writer's directory)."""
    frame = err.__traceback__
    while frame is not None:
        if f"{os.sep}tensorboard{os.sep}" in frame.tb_frame.f_code.co_filename:
            return True
        frame = frame.tb_next
    return False


def quiet_writer_threads() -> None:
    """TensorBoard's writer thread prints a traceback when its write fails (a full disk) and the same
    error is raised again in the thread that logs, at its next call, where the program reports it in one
    line: the thread's own traceback is left out. Installed once; every other thread's error is printed
    as before."""
    from tensorboard.summary.writer.event_file_writer import _AsyncWriterThread

    previous = threading.excepthook
    if getattr(previous, "quiets_writer_threads", False):
        return

    def hook(args) -> None:
        if isinstance(args.thread, _AsyncWriterThread) and isinstance(args.exc_value, OSError):
            return
        previous(args)

    hook.quiets_writer_threads = True
    threading.excepthook = hook
