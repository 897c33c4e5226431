"""``uav-replay info FILE... [--json]``: what a recording holds, like ``mcap info``.

Channels with their types, message counts and rates, time range, duration, size, compression;
for a channel read by field path (a type that is not one of ours on a role with named fields),
the path each record field is read from, or why it cannot be read.
Counts come from the summary's statistics when every file has them; otherwise the files are
streamed once (file order, payloads not decoded) and rates are measured per channel.
``--json`` prints one object for one FILE, a list for several.
"""

from __future__ import annotations

import argparse
import json
from datetime import datetime, timezone
from typing import Any

from uav_replay.replay.source import Source, open_source


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("info", help="channels, counts, rates, time range of recordings",
                              description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", metavar="FILE", help="MCAP file, rosbag2 folder")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--config", help="TOML config: [topics] and [fields.<role>] say which channel plays which role")
    p.set_defaults(func=run)


def describe(src: Source, name: str) -> dict[str, Any]:
    """The ``info`` facts of one source as a JSON-ready dict (times in ns and s)."""
    infos = src.channels
    counts: dict[str, int] = {}
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    streamed = any(c.message_count is None for c in infos) or src.recovered
    start_ns, end_ns = src.start_ns, src.end_ns
    if streamed:
        for m in src.iter_raw(log_time_order=False, payload_head=0):  # counts and times only
            t = m.log_time_ns
            counts[m.topic] = counts.get(m.topic, 0) + 1
            if m.topic not in first or t < first[m.topic]:
                first[m.topic] = t
            if m.topic not in last or t > last[m.topic]:
                last[m.topic] = t
        start_ns = min(first.values()) if first else None
        end_ns = max(last.values()) if last else None
    duration_s = (end_ns - start_ns) / 1e9 if start_ns is not None and end_ns is not None else 0.0
    fields = src.field_maps()
    channels = []
    for c in infos:
        if streamed:
            n = counts.get(c.topic, 0)
            span = (last[c.topic] - first[c.topic]) / 1e9 if n > 1 else 0.0
            rate = (n - 1) / span if span > 0 else None
        else:
            n = c.message_count or 0
            rate = n / duration_s if duration_s > 0 and n else None
        channels.append({
            "id": c.id, "topic": c.topic, "schema_name": c.schema_name, "schema_encoding": c.schema_encoding,
            "message_encoding": c.message_encoding, "message_count": n,
            "rate_hz": None if rate is None else round(rate, 3),
            "role": (r.value if (r := src.contract.role_of(c.topic)) is not None else None),
            **({"fields": fields[c.topic]} if c.topic in fields else {}),
        })
    compression: set[str] = set()
    chunks = 0
    for f in src.files:
        compression |= f.index.compression
        chunks += sum(1 for b in f.index.blocks if b.is_chunk)
    f0 = src.files[0].index
    return {
        "recording": name,
        "files": [str(p) for p in src.paths],
        "size_bytes": src.size_bytes,
        "profile": f0.header_profile,
        "library": f0.header_library,
        "message_count": sum(ch["message_count"] for ch in channels),
        "start_ns": start_ns,
        "end_ns": end_ns,
        "duration_s": round(duration_s, 6),
        "compression": sorted(compression),
        "chunks": chunks,
        "counts_from": "stream" if streamed else "summary",
        "channels": channels,
        "metadata": sorted({m.name for f in src.files for m in f.metadata()}),
        "recovered": src.recovered,
        "bytes_dropped": src.bytes_dropped,
        "warnings": list(src.warnings),
    }


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    dt = datetime.fromtimestamp(ns // 1_000_000_000, tz=timezone.utc)
    return f"{dt:%Y-%m-%dT%H:%M:%S}.{ns % 1_000_000_000:09d}Z ({ns / 1e9:.9f})"


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.2f} {unit}"
        n /= 1024
    return f"{n} B"


def format_text(d: dict[str, Any]) -> str:
    """Human-readable rendering of :func:`describe`'s dict."""
    lines = [
        f"recording:   {d['recording']} ({len(d['files'])} file{'s' if len(d['files']) != 1 else ''})",
        f"size:        {_size(d['size_bytes'])}",
        f"library:     {d['library'] or '-'}",
        f"profile:     {d['profile'] or '-'}",
        f"messages:    {d['message_count']} (counts from the {d['counts_from']})",
        f"start:       {_stamp(d['start_ns'])}",
        f"end:         {_stamp(d['end_ns'])}",
        f"duration:    {d['duration_s']:.3f} s",
        f"compression: {', '.join(d['compression']) or '-'} ({d['chunks']} chunks)",
        f"channels:    {len(d['channels'])}",
    ]
    width = max((len(c["topic"]) for c in d["channels"]), default=0)
    for c in d["channels"]:
        rate = f"{c['rate_hz']:9.2f} Hz" if c["rate_hz"] is not None else "        - Hz"
        lines.append(f"  ({c['id']:>2}) {c['topic']:<{width}} {c['message_count']:>8} msgs {rate} : "
                     f"{c['schema_name'] or '(no schema)'} [{c['schema_encoding'] or '-'}/{c['message_encoding']}]")
        f = c.get("fields")
        if isinstance(f, dict):
            lines.append(f"       read by field path: {', '.join(f'{k} <- {v}' for k, v in f.items())}")
        elif f is not None:
            lines.append(f"       cannot be read: {f}")
    lines.append(f"metadata:    {', '.join(d['metadata']) or '-'}")
    if d["recovered"]:
        lines.append(f"damaged:     {d['bytes_dropped']} bytes dropped")
    lines.extend(f"warning:     {w}" for w in d["warnings"])
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from uav_replay.app.config import load_config

    contract = load_config(getattr(args, "config", None)).contract
    results = []
    for name in args.files:
        with open_source(name, contract=contract, check_fields=False) as src:
            results.append(describe(src, name))
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
    else:
        print("\n\n".join(format_text(d) for d in results))
    return 0
