"""Where a session file's bytes go: per chunk group, per record field, zstd-compressed alone.

Each field of the fixed-layout records (MCAP message head, CDR payload fields) is cut out
of the decompressed chunks as its own column and compressed with zstd at the level the
file uses for that group; the sum over fields is not the file size (zstd sees fields
interleaved in the file) but it says which fields carry the entropy.

    python benchmarks/session_bytes.py S.mcap [S2.mcap ...]
"""
from __future__ import annotations

import sys
from collections import defaultdict

import numpy as np

from rig.session import schema as S
from rig.session.mcapfile import ZSTD_LEVEL, compressor, fixed_stride, group_levels, scan


def _leaves(dtype: np.dtype, prefix: str = ""):
    for name in dtype.names:
        sub, _ = dtype.fields[name][:2]
        if sub.names:
            yield from _leaves(sub, prefix + name + ".")
        else:
            yield prefix + name


def _get(arr: np.ndarray, path: str) -> np.ndarray:
    for p in path.split("."):
        arr = arr[p]
    return arr


def analyse(path: str) -> None:
    sc = scan(path)
    total = sc.file_size
    chunk_bytes: dict[str, int] = defaultdict(int)
    real = sc.metadata.get(S.META_SESSION, {}).get("clock") == "real"
    levels = group_levels(real)
    # group of a chunk: its first channel's topic
    by_group: dict[str, list[bytes]] = defaultdict(list)
    for b in sc.blocks:
        by_group[sc.topic(b.first_channel)].append(bytes(b.data))
    comp = {ci.chunk_start_offset: ci.compressed_size for ci in sc.chunk_indexes}
    for b in sc.blocks:
        chunk_bytes[sc.topic(b.first_channel)] += comp.get(b.offset, 0)
    print(f"{path}: {total / 1e6:.3f} MB, {len(sc.chunk_indexes)} chunks")
    for topic, size in sorted(chunk_bytes.items(), key=lambda kv: -kv[1]):
        print(f"  chunks starting on {topic or '?':12s} {size / 1e6:8.3f} MB")
    for topic, blocks in by_group.items():
        data = b"".join(blocks)
        stride = fixed_stride(data)
        if not stride:
            continue
        group = "ticks" if topic == S.TOPIC_TICK else "frames"
        level = levels.get(group, ZSTD_LEVEL)
        rec = S.TICK_REC if topic == S.TOPIC_TICK else (S.FRAME_REC if stride == S.FRAME_REC.itemsize
                                                          else S.FD_FRAME_REC)
        arr = np.frombuffer(data, rec)
        z = compressor(level)
        whole = len(z.compress(data))
        how = f"zstd {level}" if isinstance(level, int) else f"zstd {level.get('strategy', '?')}-strategy parameters"
        print(f"  {group} ({len(arr)} records of {stride} B, {how}): all in one {whole / 1e6:.3f} MB")
        rows = []
        for leaf in _leaves(rec):
            col = np.ascontiguousarray(_get(arr, leaf))
            rows.append((len(z.compress(col.tobytes())), leaf))
        for size, leaf in sorted(rows, reverse=True):
            print(f"    {leaf:28s} {size / 1e6:8.3f} MB  {size / len(arr):6.2f} B/msg")


if __name__ == "__main__":
    for p in sys.argv[1:]:
        analyse(p)
