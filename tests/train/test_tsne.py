import numpy as np
import pytest

from nerfels.errors import DatasetError
from nerfels.train.tsne import read_tsne


def test_read_tsne_returns_the_file_beside_the_model(tmp_path):
    xy = np.arange(10, dtype=np.float32).reshape(5, 2)
    np.save(tmp_path / "model.tsne.npy", xy)
    out = read_tsne(tmp_path / "model.pt", 5)
    assert out.dtype == np.float64 and out.shape == (5, 2)
    np.testing.assert_array_equal(out, xy.astype(np.float64))


def test_read_tsne_without_a_file_is_none(tmp_path):
    assert read_tsne(tmp_path / "model.pt", 5) is None


def test_read_tsne_refuses_a_wrong_shape_or_a_non_npy(tmp_path):
    np.save(tmp_path / "model.tsne.npy", np.zeros((4, 2)))
    with pytest.raises(DatasetError, match=r"expected \[5, 2\] t-SNE coordinates"):
        read_tsne(tmp_path / "model.pt", 5)
    (tmp_path / "other.tsne.npy").write_bytes(b"not numpy")
    with pytest.raises(DatasetError, match="not a t-SNE .npy"):
        read_tsne(tmp_path / "other.pt", 5)


def test_read_tsne_refuses_strings_and_non_finite_points(tmp_path):
    np.save(tmp_path / "model.tsne.npy", np.array([["a", "b"]] * 5))
    with pytest.raises(DatasetError, match=r"model.tsne.npy: expected numeric t-SNE coordinates, found dtype <U1"):
        read_tsne(tmp_path / "model.pt", 5)
    xy = np.zeros((5, 2))
    xy[3, 1] = np.nan
    np.save(tmp_path / "model.tsne.npy", xy)
    with pytest.raises(DatasetError, match="1 t-SNE points are not finite"):
        read_tsne(tmp_path / "model.pt", 5)
