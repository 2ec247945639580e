"""The shared bank's output memory: one fresh block of whole huge pages per call, or the
caller's reused buffers (a sweep's chunks), with the same numbers either way."""

import mmap

import numpy as np
import pytest
from helpers import default_svm

from pumpdiag_cli import compiled as compiled_loops
from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments import pipeline
from pumpdiag_cli.experiments.pipeline import single_model_set, sweep_chunk_columns
from pumpdiag_cli.experiments.simulate import simulate, single_fault
from pumpdiag_cli.filters import bank_kernels
from pumpdiag_cli.filters.bank import filter_tuning
from pumpdiag_cli.filters.bank_kernels import HUGE_PAGE, OutputBuffers, output_block
from pumpdiag_cli.filters.fastbank import run_fast_bank
from pumpdiag_cli.pump.model import measurement_model

CONFIG = Config()
FIELDS = ("loglik", "residual_normal", "white_normal")


def _bank(n_seeds, fault="S2", first=0):
    models = measurement_model(single_model_set(CONFIG).thetas, CONFIG.pump)
    y = simulate(CONFIG, single_fault(CONFIG, fault), range(first, first + n_seeds))
    return y, models, filter_tuning(CONFIG)


@pytest.mark.parametrize("numba", ["1", "0"], ids=["compiled", "numpy reference"])
def test_outputs_in_reused_buffers_are_the_bits_of_fresh_outputs_whatever_was_there_before(numba, monkeypatch):
    monkeypatch.setenv("PUMPDIAG_NUMBA", numba)
    if numba == "1" and not compiled_loops.enabled():
        pytest.skip("numba is not installed")
    buffers = OutputBuffers()
    # a larger batch, then a smaller and a different one in the same memory, then a larger one
    for n_seeds, fault, first in ((40, "S1", 0), (23, "S3", 100), (40, "S2", 7), (61, "S4", 3)):
        y, models, tuning = _bank(n_seeds, fault, first)
        reused = run_fast_bank(y, models, tuning, innovations=True, out=buffers)
        fresh = run_fast_bank(y, models, tuning, innovations=True)
        for field in FIELDS:
            got, ref = getattr(reused, field), getattr(fresh, field)
            assert buffers.holds(got) and not buffers.holds(ref)
            assert got.shape == ref.shape and np.array_equal(got, ref)
        np.testing.assert_array_equal(reused.state.x, fresh.state.x)
        assert not buffers.holds(reused.state.x)


def test_a_call_with_the_same_buffers_overwrites_the_last_calls_outputs():
    """The contract a caller of ``out=`` relies on and must respect: keep nothing."""
    buffers = OutputBuffers()
    first = run_fast_bank(*_bank(20, "S1"), out=buffers)
    kept = first.loglik.copy()
    second = run_fast_bank(*_bank(20, "S3", 50), out=buffers)
    assert np.shares_memory(first.loglik, second.loglik)
    assert not np.array_equal(first.loglik, kept) and np.array_equal(first.loglik, second.loglik)


@pytest.mark.skipif(not hasattr(mmap, "MADV_HUGEPAGE"), reason="no transparent huge pages here")
def test_large_outputs_are_one_block_starting_on_a_huge_page():
    block = output_block(bank_kernels.BLOCK_MIN_BYTES // 8 + 3)
    assert block.ctypes.data % HUGE_PAGE == 0 and block.flags.writeable and block.dtype == np.float64
    block[:] = 1.5                                        # every page writable, to the last
    assert block.size == bank_kernels.BLOCK_MIN_BYTES // 8 + 3 and float(block.sum()) == 1.5 * block.size
    y, models, tuning = _bank(140)                        # 140 × 400 × (5 + 5) × 8 B = 4.5 MB of outputs
    run = run_fast_bank(y, models, tuning)
    assert run.loglik.ctypes.data % HUGE_PAGE == 0
    assert run.residual_normal.ctypes.data == run.loglik.ctypes.data + run.loglik.nbytes
    small = run_fast_bank(y[:3], models, tuning)          # small outputs: one block of numpy's allocator
    assert small.loglik.base.flags.owndata and small.residual_normal.base is small.loglik.base


def test_a_sweep_chunk_returns_nothing_that_aliases_the_reused_bank_outputs(monkeypatch):
    svm, _ = default_svm()
    alphas = [0.9, 0.99, 1.0]
    banks = []
    real = pipeline.filter_model_set
    monkeypatch.setattr(pipeline, "filter_model_set", lambda *a, **k: banks.append(real(*a, **k)) or banks[-1])
    first = sweep_chunk_columns(CONFIG, svm, "S2", range(30), alphas)
    buffers = pipeline.chunk_buffers()
    assert buffers.holds(banks[0].loglik) and buffers.holds(banks[0].residual_normal)   # the bank used them
    arrays = {k: v for k, v in first.items() if isinstance(v, np.ndarray)}
    assert set(arrays) == set(pipeline.SWEEP_COLUMNS[1:])
    assert not any(buffers.holds(v) for v in arrays.values())
    kept = {k: v.copy() for k, v in arrays.items()}
    sweep_chunk_columns(CONFIG, svm, "S4", range(30, 60), alphas)   # the next chunk, in the same memory
    assert np.shares_memory(banks[0].loglik, banks[1].loglik)
    for k, v in kept.items():
        assert np.array_equal(first[k], v, equal_nan=True), k
    # the same bits as the chunk filtered into fresh memory
    monkeypatch.setattr(pipeline, "chunk_buffers", lambda: None)
    fresh = sweep_chunk_columns(CONFIG, svm, "S2", range(30), alphas)
    assert not buffers.holds(banks[2].loglik)
    for k, v in kept.items():
        assert np.array_equal(fresh[k], v, equal_nan=True), k


def test_chunk_buffers_are_one_holder_per_thread():
    import threading

    mine = pipeline.chunk_buffers()
    other = []
    thread = threading.Thread(target=lambda: other.append(pipeline.chunk_buffers()))
    thread.start()
    thread.join()
    assert pipeline.chunk_buffers() is mine and other[0] is not mine


def test_compares_chunks_in_reused_buffers_are_the_chunks_in_fresh_memory(monkeypatch):
    """A healthy chunk filters block after block into the same memory and carries the
    filters, recursions and detectors across blocks: nothing carried may be a view of it."""
    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.experiments import comparison

    config = load_config(None, ["compare.methods=[MM, SVM, IMM, chi2, CUSUM, GLR-mean, GLR-ramp]",
                                "compare.healthy_steps=700", "compare.block_steps=200",
                                "compare.probability_thresholds={MM: [0.959, 0.9599], SVM: [0.5], IMM: [0.999]}"])
    svm, _ = default_svm()
    calls = []
    real = comparison.run_fast_bank
    monkeypatch.setattr(comparison, "run_fast_bank", lambda *a, **k: calls.append(k.get("out")) or real(*a, **k))
    reused = (comparison.healthy_chunk(config, svm, range(12)), comparison.scenario_chunk(config, svm, "S2", range(12)))
    assert len(calls) == 5 and all(out is pipeline.chunk_buffers() for out in calls)   # 4 blocks, 1 scenario
    monkeypatch.setattr(comparison, "chunk_buffers", lambda: None)
    fresh = (comparison.healthy_chunk(config, svm, range(12)), comparison.scenario_chunk(config, svm, "S2", range(12)))
    assert calls[5:] == [None] * 5 and reused[0]["alarms"].sum() > 0
    for got, ref in zip(reused, fresh, strict=True):
        assert got.equals(ref)
