"""t-SNE of the learned Nerfel codes (paper, fig. "Visualising Mined Nerfel Codes").

Codes live on the unit sphere, so the embedding uses the cosine metric.  The perplexity
is adapted to the number of Nerfels ``N`` (scikit-learn needs ``perplexity < N``):
``min(30, max(1, (N - 1) / 3))``.  Fewer than three codes are laid out on a line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def tsne_perplexity(n: int) -> float:
    """Perplexity used for ``n`` codes (module docstring)."""
    return float(min(30.0, max(1.0, (n - 1) / 3.0)))


def tsne_codes(codes: np.ndarray,  # [N, d_c]
               seed: int = 0) -> np.ndarray:
    """2D t-SNE coordinates ``[N, 2]`` of the codes (deterministic for a seed)."""
    codes = np.asarray(codes, np.float64)
    n = len(codes)
    if n < 3:
        return np.stack([np.arange(n, dtype=np.float64) - (n - 1) / 2, np.zeros(n)], -1)
    from sklearn.manifold import TSNE

    tsne = TSNE(n_components=2, perplexity=tsne_perplexity(n), metric="cosine", init="random",
                random_state=seed, max_iter=1000)
    return tsne.fit_transform(codes)


def read_tsne(model_path: str | Path, n_codes: int) -> np.ndarray | None:
    """The ``[n_codes, 2]`` t-SNE that ``nerfels train`` writes beside a model
    (``MODEL.tsne.npy``), or None when there is none; DatasetError when it is not a
    ``.npy`` of one 2D point per training code."""
    from nerfels.errors import NUMPY_FILE_ERRORS, DatasetError

    path = Path(model_path).with_suffix(".tsne.npy")
    if not path.exists():
        return None
    try:
        xy = np.load(path, allow_pickle=False)
    except NUMPY_FILE_ERRORS as exc:  # a folder, empty, truncated
        raise DatasetError(path, f"not a t-SNE .npy ({type(exc).__name__}: {exc})") from None
    if xy.shape != (n_codes, 2):
        raise DatasetError(path, f"expected [{n_codes}, 2] t-SNE coordinates (one per training code), "
                                 f"found shape {xy.shape}")
    if not (np.issubdtype(xy.dtype, np.floating) or np.issubdtype(xy.dtype, np.integer)):
        raise DatasetError(path, f"expected numeric t-SNE coordinates, found dtype {xy.dtype}")
    xy = np.asarray(xy, np.float64)
    if not np.isfinite(xy).all():
        raise DatasetError(path, f"{int((~np.isfinite(xy)).any(axis=1).sum())} t-SNE points are not finite")
    return xy


def thumbnails(mined) -> np.ndarray:
    """One crop per Nerfel ``[N, S, S, 3]`` uint8: its first training crop (else its first crop)."""
    out = np.zeros((mined.n_nerfels, mined.crop_size, mined.crop_size, 3), np.uint8)
    for n in range(mined.n_nerfels):
        rows = mined.crops_of(n, "train")
        rows = rows if len(rows) else mined.crops_of(n)
        if len(rows):
            out[n] = mined.rgb[rows[0]]
    return out


def plot_tsne(xy: np.ndarray,  # [N, 2]
              thumbs: np.ndarray,  # [N, S, S, 3] uint8
              path: str | Path, title: str = "t-SNE of Nerfel codes") -> Path:
    """Save a PNG with each Nerfel's crop thumbnail drawn at its t-SNE position."""
    import matplotlib

    matplotlib.use("Agg")  # no display; set here so importing nerfels never changes it
    import matplotlib.pyplot as plt
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 8), dpi=100)
    ax.scatter(xy[:, 0], xy[:, 1], s=4, c="k")
    zoom = 28.0 / max(thumbs.shape[1], 1) if len(thumbs) else 1.0
    for p, im in zip(xy, thumbs):
        ax.add_artist(AnnotationBbox(OffsetImage(im, zoom=zoom), (p[0], p[1]), frameon=True, pad=0.1))
    if len(xy):
        lo, hi = xy.min(0), xy.max(0)
        pad = 0.08 * np.maximum(hi - lo, 1e-6)
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_title(f"{title} (N = {len(xy)}, perplexity {tsne_perplexity(len(xy)):g})")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
