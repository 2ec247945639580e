"""The compiled CSV text (numba) is Python's: every number as ``"%.10g" % v`` writes it, and a
large table's file the same bytes as the Python column writer and as pandas' ``to_csv``;
streamed tables are the file of their concatenation."""

import numpy as np
import pandas as pd
import pytest

from pumpdiag_cli.io import tablefiles

pytest.importorskip("numba")
from pumpdiag_cli.io import csvtext


def tricky_numbers(rng: np.random.Generator) -> np.ndarray:
    """Every magnitude the fast path handles and the edges where it hands over to Python."""
    powers = 10.0 ** np.arange(-20, 35)
    return np.concatenate([
        rng.normal(size=20_000), rng.uniform(size=20_000),
        np.exp(rng.uniform(-40, 85, 40_000)) * rng.choice([-1.0, 1.0], 40_000),   # 1e-17 … 1e37, both signs
        np.round(rng.normal(size=10_000) * 1e4) / 1e4, np.arange(-2000, 2000) * 0.001, np.arange(4000) / 400.0,
        powers, np.nextafter(powers, 0), np.nextafter(powers, np.inf),            # e off by one next to 10^k
        # exact and near ties at the tenth significant digit (round half to even on the exact value)
        (rng.integers(10**9, 10**10, 20_000) + 0.5) / 10.0 ** rng.integers(0, 15, 20_000),
        [0.0, -0.0, -0.0, 0.0, np.inf, -np.inf, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
         0.5, 1.5, 2.5, 1e-5, 1e-4, 9.99995e-5, 123456789.05, 1234567890.5, 9999999999.5, 99999.999995, 1e10, 1e9],
        np.repeat(rng.normal(size=500), 3),                                         # repeats (copied, not redone)
    ])


def test_every_number_is_written_as_python_writes_it():
    values = tricky_numbers(np.random.default_rng(7))
    text, lengths = csvtext.format_floats(values)
    got = [bytes(text[i, :lengths[i]]).decode() for i in range(len(values))]
    expected = [tablefiles.CSV_FLOAT_FORMAT % v for v in values.tolist()]
    wrong = [(v, g, e) for v, g, e in zip(values.tolist(), got, expected) if g != e]
    assert not wrong, wrong[:5]
    assert tablefiles.CSV_FLOAT_FORMAT % np.nan == "nan" and bytes(csvtext.format_floats(np.array([np.nan]))[0][0, :3]) == b"nan"


def table(rows: int, rng: np.random.Generator) -> pd.DataFrame:
    v = rng.normal(size=rows)
    return pd.DataFrame({
        "run": np.where(v > 0, "pump_ü", "pump-2"), "step": np.arange(rows) - rows // 2,
        "big": rng.integers(-2**62, 2**62, rows), "small": (np.arange(rows) % 7).astype(np.uint8),
        "flag": v > 1, "p": np.abs(v) / 10, "same_as_p": np.abs(v) / 10, "gaps": np.where(v > 0.5, np.nan, v),
        "zero": np.where(v > 0, 0.0, -0.0), "tricky": tricky_numbers(rng)[:rows],
        "label": pd.Series(np.where(v > -1, "a", None), dtype=object),
    })


def test_a_large_table_has_the_python_writers_bytes_and_pandas(tmp_path, monkeypatch):
    frame = table(12_000, np.random.default_rng(3))
    assert len(frame) >= tablefiles._COMPILED_ROWS and isinstance(tablefiles._csv_columns(frame, True), csvtext.Table)
    tablefiles.write_csv(tmp_path / "compiled.csv", frame)
    monkeypatch.setenv("PUMPDIAG_NUMBA", "0")
    tablefiles.write_csv(tmp_path / "python.csv", frame)
    frame.to_csv(tmp_path / "pandas.csv", index=False, float_format="%.10g", lineterminator="\n")
    compiled = (tmp_path / "compiled.csv").read_bytes()
    assert compiled == (tmp_path / "python.csv").read_bytes()
    assert compiled == (tmp_path / "pandas.csv").read_bytes()


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_a_table_written_block_by_block_is_the_file_of_the_whole_table(tmp_path, fmt):
    pytest.importorskip("pyarrow")
    rng = np.random.default_rng(5)
    sizes = [30_000, 1, 75_000, 0, 60_000, 12_345]           # over the 100,000-row slices, unevenly
    blocks = [pd.DataFrame({"run": np.full(n, f"r{i}"), "step": np.arange(n), "s": rng.normal(size=n)})
              for i, n in enumerate(sizes)]
    whole = pd.concat(blocks, ignore_index=True)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    tablefiles.write_table(tmp_path / "a", "t", whole, fmt)
    tablefiles.write_table_blocks(tmp_path / "b", "t", iter(blocks), fmt)
    assert (tmp_path / "a" / f"t.{fmt}").read_bytes() == (tmp_path / "b" / f"t.{fmt}").read_bytes()
    small = [b.iloc[:10] for b in blocks]                      # a small table: one frame, one write
    tablefiles.write_table(tmp_path / "a", "u", pd.concat(small, ignore_index=True), fmt)
    tablefiles.write_table_blocks(tmp_path / "b", "u", iter(small), fmt)
    assert (tmp_path / "a" / f"u.{fmt}").read_bytes() == (tmp_path / "b" / f"u.{fmt}").read_bytes()
    assert tablefiles.write_table_blocks(tmp_path / "b", "none", iter([]), fmt) is None
    assert not list((tmp_path / "b").glob("none.*"))
