"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def procedural_views(tmp_path_factory):
    """``make(views, seed) -> folder``: 2 simple scenes of the procedural objects (one folder per arguments)."""
    made: dict[tuple[int, int], Path] = {}

    def make(views: int, seed: int) -> Path:
        if (views, seed) not in made:
            from datagen.__main__ import main as datagen_main

            out = tmp_path_factory.mktemp("views")
            assert datagen_main(["--out", str(out), "--scenes", "2", "--views", str(views), "--objects", "procedural",
                                 "--scene-type", "simple", "--seed", str(seed), "--no-progress"]) == 0
            made[views, seed] = out
        return made[views, seed]

    return make
