"""How the dataset's Parquet files are written (issue 25): uncompressed, without column
statistics, numeric columns non-nullable; the values read back are the same bits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from sitstand_cli.io.store import read_arrays, read_table, write_table


def test_written_values_come_back_bit_for_bit(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    x = rng.normal(size=1000) * 10.0 ** rng.integers(-300, 300, 1000)
    x[[3, 5, 7, 9]] = [np.nan, -0.0, np.inf, -np.inf]
    cols = {"time": np.arange(1000) / 200.0, "x": x, "i": np.arange(1000, dtype=np.int64) - 500,
            "flag": x > 0, "label": np.array(["a", "bb", None, "c"] * 250, dtype=object)}
    path = tmp_path / "t.parquet"
    write_table(path, cols, {"stream": "test"})
    back, meta = read_arrays(path)
    assert meta == {"stream": "test"}
    for name in ("time", "x", "i", "flag"):
        assert back[name].dtype == cols[name].dtype and back[name].tobytes() == cols[name].tobytes(), name
    assert list(back["label"]) == list(cols["label"])
    df, _ = read_table(path)
    assert df["x"].to_numpy().tobytes() == x.tobytes()

    md = pq.ParquetFile(path).metadata
    schema = pq.read_schema(path)
    assert [f.nullable for f in schema] == [False, False, False, False, True]  # only the column with a null
    for j in range(md.num_columns):
        chunk = md.row_group(0).column(j)
        assert chunk.compression == "UNCOMPRESSED"
        assert not chunk.is_stats_set
