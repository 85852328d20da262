# Reads a gazeline frame table with pyarrow, pandas, DuckDB and Polars (see frame_table_sample.rs):
#   cargo run -p gazeline-formats --example frame_table_sample -- /tmp/sample.parquet
#   pip install pandas pyarrow duckdb polars && python3 crates/formats/examples/read_frame_table.py /tmp/sample.parquet
import sys, json
path = sys.argv[1]
import pyarrow.parquet as pq, pyarrow as pa
f = pq.ParquetFile(path)
print("== pyarrow", pa.__version__)
print("row groups:", f.metadata.num_row_groups, "rows:", f.metadata.num_rows, "codec:", f.metadata.row_group(0).column(0).compression)
print(f.schema_arrow)
meta = json.loads(f.schema_arrow.metadata[b"gazeline"])
print("gazeline meta:", {k: meta[k] for k in ["episode_id", "fps", "width_px", "image_encoding", "subtask_names"]})
t = f.read()
print("state[0]:", t.column("state")[0], type(t.column("state").type).__name__)
print("gaze_left_px:", t.column("gaze_left_px").to_pylist())

import pandas as pd
print("\n== pandas", pd.__version__)
df = pd.read_parquet(path)
print(df[["frame_index", "timestamp", "state", "gaze_left_px", "gaze_valid", "subtask_index", "subtask"]])
print("type(state[0]):", type(df.state[0]), df.state[0].dtype, df.state[0].shape, " image_left[0]:", type(df.image_left[0]), df.image_left[0][:8])
print(df.dtypes)

import duckdb
print("\n== duckdb", duckdb.__version__)
con = duckdb.connect()
print(con.sql(f"DESCRIBE SELECT * FROM '{path}'").fetchall())
print(con.sql(f"SELECT frame_index, timestamp, state, state[10] AS gripper, gaze_left_px, subtask, octet_length(image_left) AS png_bytes FROM '{path}'"))
print(con.sql(f"SELECT key, octet_length(value) AS bytes FROM parquet_kv_metadata('{path}')"))
print(con.sql(f"SELECT CAST(state AS FLOAT[10]) AS state10, typeof(CAST(state AS FLOAT[10])) AS t FROM '{path}' LIMIT 1"))
print(con.sql(f"SELECT row_group_id, path_in_schema, compression FROM parquet_metadata('{path}') LIMIT 4"))

import polars as pl
print("\n== polars", pl.__version__)
d = pl.read_parquet(path)
print(d.schema)
print(d.select("frame_index", "timestamp", "state", "gaze_left_px", "subtask_index", "subtask"))
print("state[0] ->", d["state"][0], " gaze sum x:", d.select(pl.col("gaze_left_px").arr.get(0).sum()).item())
