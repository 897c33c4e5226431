"""Session fixtures: the corpus (built once under pytest's tmp folder) and a CLI environment."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.reliability.corpus import Case, build_corpus, cli_env


@pytest.fixture(scope="session")
def corpus(tmp_path_factory) -> dict[str, Case]:
    return build_corpus(tmp_path_factory.mktemp("corpus"))


@pytest.fixture(scope="session")
def env(tmp_path_factory) -> dict[str, str]:
    """HOME in a temporary folder (rerun, matplotlib write there), shared so caches are warm."""
    home = tmp_path_factory.mktemp("home")
    e = cli_env(home)
    e["MPLCONFIGDIR"] = str(home / "mpl")
    return e
