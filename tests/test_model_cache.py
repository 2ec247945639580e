"""The trained-SVM cache keeps whole entries, refuses damaged ones and stays bounded."""

import time

import numpy as np

from pumpdiag_cli.diagnosis.svm import PosteriorModel
from pumpdiag_cli.io import model_cache


def arrays(n_sv=4, classes=3):
    pairs = classes * (classes - 1) // 2
    return PosteriorModel(classes=np.arange(classes), mean=np.zeros(5), scale=np.ones(5),
                          support=np.ones((n_sv, 5)), gamma=0.5, ovo=np.ones((n_sv, pairs)),
                          intercept=np.zeros(pairs), slope=-np.ones(classes), offset=np.zeros(classes))


def test_entries_round_trip_are_checked_and_the_least_recently_used_go_first(tmp_path, monkeypatch):
    monkeypatch.setattr(model_cache, "MAX_ENTRIES", 2)
    states = {"S0": ["S0", "S1", "S2"]}
    (tmp_path / "mine").mkdir()                                   # not an entry: never removed
    for name in ("svm-a", "file-b"):
        model_cache._write(tmp_path / name, {}, {"S0": arrays()})
        time.sleep(0.02)
    got = model_cache._read(tmp_path / "svm-a", states, ())          # used: now the most recent
    assert got is not None and all(np.array_equal(x, y) for x, y in zip(got["S0"], arrays()))
    assert isinstance(got["S0"].gamma, float)
    time.sleep(0.02)
    model_cache._write(tmp_path / "svm-c", {}, {"S0": arrays()})
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != ".lock") == ["mine", "svm-a", "svm-c"]   # file-b: LRU
    monkeypatch.setattr(model_cache, "MAX_ENTRIES", 10)
    model_cache._write(tmp_path / "svm-d", {}, {"S0": arrays()._replace(ovo=np.ones((4, 2)))})  # wrong shape
    assert model_cache._read(tmp_path / "svm-d", states, ()) is None
    bad = arrays()._replace(support=np.full((4, 5), np.nan))
    model_cache._write(tmp_path / "svm-e", {}, {"S0": bad})
    assert model_cache._read(tmp_path / "svm-e", states, ()) is None    # not finite
    assert model_cache._read(tmp_path / "missing", states, ()) is None
