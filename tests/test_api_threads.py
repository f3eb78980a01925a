"""The thread count of the Python API (session 18's decision): ``solve_pair``, ``evaluate``
and ``basin`` run on one torch thread by default, as every command does, and put the
process's own count back; ``threads=None`` leaves torch's setting alone.  Before, the API
ran on torch's default (every core) while the CLI used one, so the README's example
printed other figures than ``nerfels solve`` unless ``OMP_NUM_THREADS=1`` was set."""

from __future__ import annotations

import inspect

import pytest

import nerfels
from tests.helpers import torch_threads


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    from nerfels.data.synth import SynthConfig, write_synthetic_sequence

    return write_synthetic_sequence(tmp_path_factory.mktemp("thr") / "S", SynthConfig(frames=6, width=64, height=48),
                                    progress=False)


@pytest.fixture(scope="module")
def pair(room):
    return nerfels.open_pair(room, 0, 2)


class ThreadsSeen:
    """An observer noting torch's thread count at every event of the solve."""

    def __init__(self):
        self.seen: set[int] = set()

    def on_event(self, event) -> None:
        import torch

        self.seen.add(torch.get_num_threads())


def test_solve_pair_runs_on_one_thread_and_puts_the_process_count_back(pair):
    import torch

    with torch_threads(2):  # a process that set its own count
        for threads, want in ((1, {1}), (2, {2}), (None, {2})):
            seen = ThreadsSeen()
            kw = {} if threads == 1 else {"threads": threads}  # 1: the default, not passed
            result = nerfels.solve_pair(pair, method="planar", features="gt", options={"iters": 3}, observers=[seen],
                                        **kw)
            assert result.status == "ok"
            assert seen.seen == want, (threads, seen.seen)
            assert torch.get_num_threads() == 2  # put back (None: never changed)
    with pytest.raises(nerfels.NerfelsError, match="threads must be an integer >= 1, got 0"):
        nerfels.solve_pair(pair, method="planar", features="gt", threads=0)


def test_the_api_and_the_commands_default_to_the_same_thread_count():
    from nerfels.cli import build_parser

    commands = build_parser().commands
    for fn, command in ((nerfels.solve_pair, "solve"), (nerfels.evaluate, "eval"), (nerfels.basin, "basin")):
        api = inspect.signature(fn).parameters["threads"].default
        cli = commands[command].get_default("threads")
        assert api == cli == 1, (fn.__name__, api, command, cli)
        assert "threads" in (fn.__doc__ or "")  # the docstring says what it does
    assert "solve_pair" in commands["solve"].format_help()  # and solve --help says the API agrees


def test_evaluate_solves_on_its_threads_and_puts_the_process_count_back(room, tmp_path, monkeypatch):
    # the pairs are solved at the call's count (torch's and OpenCV's, as ``eval --threads``),
    # read inside the solve; this process's counts are back after the call
    import cv2
    import torch

    import nerfels.methods.pnp as pnp_module

    seen: list[tuple[int, int]] = []
    estimate = pnp_module.estimate_pnp

    def noting(*a, **kw):
        seen.append((torch.get_num_threads(), cv2.getNumThreads()))
        return estimate(*a, **kw)

    monkeypatch.setattr(pnp_module, "estimate_pnp", noting)
    cv_before = cv2.getNumThreads()
    with torch_threads(3):
        for threads, want in ((2, (2, 2)), (1, (1, 1))):
            seen.clear()
            kw = {} if threads == 1 else {"threads": threads}
            doc = nerfels.evaluate(room, [("frame-000000", "frame-000002")], "pnp", tmp_path / f"t{threads}",
                                   features="gt", progress=False, **kw)
            assert doc["pairs"][0]["status"] == "ok"
            assert seen and set(seen) == {want}, (threads, seen)
            assert torch.get_num_threads() == 3 and cv2.getNumThreads() == cv_before


def test_basin_maps_on_its_threads_and_puts_the_process_count_back(pair):
    import torch

    from nerfels.eval.basin import BasinConfig

    seen = ThreadsSeen()
    with torch_threads(3):
        doc = nerfels.basin(pair, method="planar", features="gt", options={"iters": 2}, threads=2,
                            config=BasinConfig(grid=1, per_cell=1),
                            on_run=lambda d: seen.on_event(None))
        assert len(doc["runs"]) == 1 and seen.seen == {2}
        assert torch.get_num_threads() == 3
