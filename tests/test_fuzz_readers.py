"""Property-based fuzz of every reader (tests/fuzz_targets.py): random bytes and mutations of a valid file
give a result or the project's own error, never another exception. Cheap here (a fixed, derandomized set
of examples per reader); ``make fuzz`` runs the long search, and the crash files it keeps in
tests/fuzz_corpus/ are replayed below."""

from __future__ import annotations

import itertools

import pytest

pytest.importorskip("hypothesis", reason="the Blender-only venvs (4.2 LTS, 5.2) run -m blender, no fuzz")
from hypothesis import HealthCheck, given, settings  # noqa: E402

from tests.fuzz_targets import BY_NAME, CORPUS, TARGETS, inputs, run_target  # noqa: E402

EXAMPLES = {"ifc": 6, "ifc-geometry": 3, "rtabmap-db": 8, "project-toml": 10, "cloud-e57": 8}
_SEEDS: dict[str, bytes] = {}
_COUNTER = itertools.count()


def _seed(target, tmp_path_factory) -> bytes:
    if target.name not in _SEEDS:
        _SEEDS[target.name] = target.seed(tmp_path_factory.mktemp(f"seed-{target.name}"))
    return _SEEDS[target.name]


@pytest.mark.parametrize("target", TARGETS, ids=lambda t: t.name)
def test_reader_survives_fuzz(target, tmp_path_factory):
    seed = _seed(target, tmp_path_factory)
    folder = tmp_path_factory.mktemp(f"fuzz-{target.name}")
    seed_path = folder / f"seed{target.suffix}"
    seed_path.write_bytes(seed)
    assert run_target(target, seed_path) == "ok"  # the seed is a valid file: mutations start from real data

    @settings(
        max_examples=EXAMPLES.get(target.name, 14),
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(inputs(seed))
    def fuzz(data):
        path = folder / f"case{next(_COUNTER)}{target.suffix}"
        path.write_bytes(data)
        try:
            assert run_target(target, path) in ("ok", "error")
        finally:
            path.unlink()

    fuzz()


def _corpus() -> list:
    if not CORPUS.is_dir():
        return []
    return sorted(
        p
        for p in CORPUS.glob("*/*")
        if p.name != "README.txt" and p.parent.name in BY_NAME and p.suffix == BY_NAME[p.parent.name].suffix
    )


def _notes(folder) -> dict[str, str]:
    readme = folder / "README.txt"
    lines = readme.read_text().splitlines() if readme.is_file() else []
    return dict(line.split(": ", 1) for line in lines if ": " in line)


@pytest.mark.parametrize("case", _corpus(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_fuzz_corpus_replays_cleanly(case, tmp_path):
    """Files that once crashed a reader or were read as something they are not (kept by ``make fuzz`` or
    from issue 14, README.txt says what they did) now give a result or a BimlocError; the issue's broken
    inputs must give the error."""
    target = BY_NAME[case.parent.name]
    path = tmp_path / f"case{target.suffix}"
    path.write_bytes(case.read_bytes())
    outcome = run_target(target, path)
    assert (
        outcome == "error"
        if "before issue 14" in _notes(case.parent).get(case.name, "")
        else outcome
        in (
            "ok",
            "error",
        )
    )
