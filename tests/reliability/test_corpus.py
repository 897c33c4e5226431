"""Every command on every corpus case: a documented exit code, a one-line error or warnings plus
partial results, never a traceback; truncated files give back every message complete before the
cut; ``recover`` writes a valid indexed copy; hostile lengths allocate nothing."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.reliability.corpus import (main_in_process, ALLOWED_EXIT, Case, chunk_messages, chunks, command_args, run_cli, walk)
from uav_replay.replay.source import open_source

IN_PROCESS = ("info", "check", "recover")
# The exit code each case must give, per command (the documented contract, README table).
EXPECTED = {
    "intact": {"info": 0, "check": 0, "recover": 0},
    "truncated_60pct": {"info": 0, "recover": 3},
    "truncated_summary": {"info": 0, "recover": 0},
    "crc_mismatch": {"info": 0, "recover": 3},
    "truncated_after_magic": {"info": 2, "check": 2, "recover": 1},
    "zero_bytes": {"info": 2, "check": 2, "recover": 1},
    "not_mcap": {"info": 2, "check": 2, "recover": 1},
    "magic_only": {"info": 2, "check": 2, "recover": 1},
    "empty_channels": {"info": 0, "recover": 0},
    "split_missing_middle": {"info": 0, "recover": 3},
    "duplicate_channel_ids": {"info": 0, "recover": 3},
    "huge_records_length": {"info": 0, "recover": 3},
}


@pytest.mark.parametrize("command", IN_PROCESS)
def test_every_case_in_process(corpus, tmp_path, capsys, caplog, command) -> None:
    for name, case in corpus.items():
        caplog.clear()
        rc, out, err = main_in_process(command_args(command, case, tmp_path), capsys)
        assert rc in ALLOWED_EXIT[command], (name, command, rc, err)
        want = EXPECTED.get(name, {}).get(command)
        if want is not None:
            assert rc == want, (name, command, rc, err)
        if rc == 2 or (command == "recover" and rc == 1):
            errors = [line for line in err.splitlines() if ": error: " in line]
            assert len(errors) == 1, (name, command, err)  # one line saying what was wrong
        else:
            assert out.strip(), (name, command)  # partial results printed
        warned = [r for r in caplog.records if r.levelname == "WARNING"]
        failed = rc == 2 or (command == "recover" and rc == 1)
        if name.startswith("truncated_") and name not in ("truncated_summary", "truncated_footer") and not failed:
            assert warned, (name, command)  # the loss is said


# One case per family for the real CLI in a subprocess (every case runs in-process above;
# scripts/reliability_table.py runs the whole matrix in subprocesses).
SUBPROCESS_CASES = {"truncated_60pct": "check", "truncated_record_header": "info", "crc_mismatch": "recover",
                    "compression_mislabelled": "check", "huge_records_length": "info", "not_mcap": "check",
                    "zero_bytes": "recover", "service_schema": "check", "stamps_far_future": "check",
                    "duplicate_channel_ids": "info", "split_missing_middle": "check"}


def test_real_cli_never_prints_a_traceback(corpus, tmp_path, env) -> None:
    for name, command in SUBPROCESS_CASES.items():
        case = corpus[name]
        r = run_cli(command_args(command, case, tmp_path), env=env, timeout_s=60)
        assert not r.timed_out, (name, command)
        assert not r.traceback, (name, command, r.stderr)
        assert r.exit_code in ALLOWED_EXIT[command], (name, command, r.exit_code, r.stderr)
        assert r.max_rss_mb < 200, (name, command, r.max_rss_mb)


@pytest.mark.parametrize("name", ["huge_chunk_length", "huge_records_length", "huge_uncompressed_size",
                                  "huge_string_length"])
def test_huge_declared_lengths_allocate_nothing(corpus, tmp_path, env, name) -> None:
    r = run_cli(["recover", str(corpus[name].path), "-o", str(tmp_path / "out.mcap"), "--force"], env=env)
    assert r.exit_code == 3 and not r.traceback, r.stderr
    base = run_cli(["recover", str(corpus["intact"].path), "-o", str(tmp_path / "ok.mcap"), "--force"], env=env)
    assert r.max_rss_mb < base.max_rss_mb + 30, (r.max_rss_mb, base.max_rss_mb)


def _file_order(path: Path) -> list[tuple]:
    with open(path, "rb") as f:
        return [(c.topic, m.sequence, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("name", ["truncated_30pct", "truncated_60pct", "truncated_90pct", "truncated_record_header",
                                  "truncated_chunk_header", "truncated_summary", "truncated_footer"])
def test_truncation_returns_everything_complete_before_the_cut(corpus, name) -> None:
    case = corpus[name]
    intact = corpus["intact"].path.read_bytes()
    whole = [c for c in chunks(intact) if c.end <= case.cut]
    must = sum(len(chunk_messages(intact, c)) for c in whole)
    cut_chunk = next((c for c in chunks(intact) if c.start < case.cut < c.end), None)
    reference = _file_order(corpus["intact"].path)
    with open_source(case.path) as src:
        got = [(m.topic, m.sequence, m.log_time_ns, m.data) for m in src.iter_raw(log_time_order=False)]
        dropped = src.bytes_dropped
    assert got == reference[:len(got)]  # nothing invented, file order kept
    assert len(got) >= must  # every chunk complete before the cut, fully
    if cut_chunk is not None:
        assert len(got) <= must + len(chunk_messages(intact, cut_chunk))
        assert dropped > 0
    else:
        assert len(got) == len(reference) and dropped == 0  # the cut was past the data


@pytest.mark.parametrize("name", ["crc_mismatch", "compression_unknown", "compression_mislabelled",
                                  "huge_records_length", "huge_uncompressed_size"])
def test_one_bad_chunk_costs_that_chunk_only(corpus, name) -> None:
    intact = corpus["intact"].path.read_bytes()
    chs = chunks(intact)
    bad = chs[len(chs) // 2]
    expected = [m for c in chs if c is not bad for m in chunk_messages(intact, c)]
    with open_source(corpus[name].path) as src:
        got = [(m.channel_id, m.sequence, m.log_time_ns) for m in src.iter_raw(log_time_order=False)]
        assert any(f"block at byte {bad.start}" in w for w in src.warnings), src.warnings
        assert src.bytes_dropped == bad.end - bad.start
    assert got == expected


def test_recover_rebuilds_an_indexed_copy(corpus, tmp_path, capsys) -> None:
    out = tmp_path / "rec.mcap"
    src_path = corpus["truncated_60pct"].path
    before = src_path.read_bytes()
    rc, stdout, _ = main_in_process(["recover", str(src_path), "-o", str(out)], capsys)
    assert rc == 3 and "kept" in stdout and "dropped" in stdout
    assert src_path.read_bytes() == before  # input untouched
    with open_source(src_path) as s:
        want = [(m.topic, m.sequence, m.log_time_ns, m.data) for m in s.iter_raw(log_time_order=False)]
    with open(out, "rb") as f:  # the plain mcap seeking reader accepts it: summary + indexes
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [(c.topic, m.sequence, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
        assert summary is not None and summary.chunk_indexes
        assert summary.statistics.message_count == len(want)
    assert got == want
    # a file without its summary is scanned: metadata and attachments in the data section survive
    rc, _, _ = main_in_process(["recover", str(corpus["truncated_summary"].path), "-o", str(tmp_path / "s.mcap")], capsys)
    assert rc == 0
    with open(tmp_path / "s.mcap", "rb") as f:
        reader = make_reader(f)
        assert [m.name for m in reader.iter_metadata()] == ["uav_replay.truth"]
        assert [(a.name, a.data) for a in reader.iter_attachments()] == [("calibration.yaml", b"flir: {fx: 200}\n")]
    rc, _, err = main_in_process(["recover", str(src_path), "-o", str(out)], capsys)
    assert rc == 4 and "--force" in err  # output exists
    rc, _, _ = main_in_process(["recover", str(corpus["intact"].path), "-o", str(tmp_path / "full.mcap")], capsys)
    assert rc == 0
    assert _file_order(tmp_path / "full.mcap") == _file_order(corpus["intact"].path)
    assert not list(tmp_path.glob("*.partial"))


def test_recover_of_nothing_writes_nothing(corpus, tmp_path, capsys) -> None:
    for name in ("zero_bytes", "not_mcap", "magic_only"):
        rc, _, err = main_in_process(["recover", str(corpus[name].path), "-o", str(tmp_path / f"{name}.mcap")], capsys)
        assert rc == 1 and "nothing recovered" in err
        assert not (tmp_path / f"{name}.mcap").exists()


def test_split_bag_with_missing_middle_reads_the_rest(corpus) -> None:
    case: Case = corpus["split_missing_middle"]
    with open_source(case.path) as src:
        n = sum(1 for _ in src.iter_raw())
        assert [p.name for p in src.paths] == ["split_0.mcap", "split_2.mcap"]
        assert any("split_1.mcap is missing" in w for w in src.warnings)
    each = sum(len(_file_order(case.path / f)) for f in ("split_0.mcap", "split_2.mcap"))
    assert n == each


def test_duplicate_channel_id_is_named(corpus) -> None:
    with open_source(corpus["duplicate_channel_ids"].path) as src:
        list(src.iter_raw())
        assert sum("channel id 1 defined twice" in w for w in src.warnings) == 1


def test_walk_sees_the_whole_base(corpus) -> None:
    """The corpus helpers parse the base exactly (guards the byte offsets the cases rely on)."""
    buf = corpus["intact"].path.read_bytes()
    recs = walk(buf)
    assert recs[-1].opcode == 0x02 and recs[-1].end == len(buf) - 8  # footer, then the end magic
    assert len(chunks(buf)) >= 10
    with open(corpus["intact"].path, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert n == sum(len(chunk_messages(buf, c)) for c in chunks(buf)) > 300
