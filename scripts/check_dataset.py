"""Open a JIF bench dataset with pyarrow, as LeRobot's loader would, and check it.

Usage: python3 scripts/check_dataset.py DIR
Needs `pip install pyarrow`. Prints one line per check and exits non-zero on the first failure.
"""
import json
import sys
from pathlib import Path

import pyarrow.parquet as pq

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def main() -> None:
    root = Path(sys.argv[1])
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0", info["codebase_version"]
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks_table = pq.read_table(root / "meta/tasks.parquet")
    pandas_meta = json.loads(tasks_table.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["__index_level_0__"], "tasks are indexed by their text"
    tasks = tasks_table.to_pylist()
    print("tasks: " + ", ".join(f"{t['task_index']}={t['__index_level_0__']!r}" for t in tasks))
    assert len(episodes) == info["total_episodes"], "episode count"
    assert len(tasks) == info["total_tasks"], "task count"
    print(f"info: {info['total_episodes']} episodes, {info['total_frames']} frames at {info['fps']} fps")
    frames = 0
    for file_index in sorted({e["data/file_index"] for e in episodes}):
        path = root / info["data_path"].format(chunk_index=0, file_index=file_index)
        table = pq.read_table(path)
        mine = [e for e in episodes if e["data/file_index"] == file_index]
        assert table.num_rows == sum(e["length"] for e in mine), f"{path}: row count"
        for key, feature in info["features"].items():
            assert key in table.column_names, f"{path}: missing {key}"
            if feature["dtype"] == "image":
                first = table.column(key)[0].as_py()
                assert first["bytes"].startswith(PNG_MAGIC), f"{path}: {key} is not PNG"
            elif feature["dtype"] == "float32" and feature["shape"] != [1]:
                width = len(table.column(key)[0].as_py())
                assert width == feature["shape"][0], f"{path}: {key} has width {width}"
        frames += table.num_rows
        print(f"{path.relative_to(root)}: {table.num_rows} rows, {len(table.column_names)} columns")
    assert frames == info["total_frames"], "total frames"
    has_action = "action" in info["features"]
    print(f"ok: {frames} frames, action column: {'yes' if has_action else 'no'}")


if __name__ == "__main__":
    main()
