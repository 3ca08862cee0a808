"""slam.map may name a shipped world's map portably (world:NAME)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mbotd.errors import UserError
from mbotd.maps import load_map
from mbotd.sim.world import load_world
from mbotd.tasks.slam import map_path


def test_world_reference_resolves_to_the_shipped_map_and_paths_pass_through() -> None:
    p = Path(map_path("world:event2"))
    assert p.name == "event2.yaml" and p.exists()
    # The same grid the simulator's world is built from.
    w = load_world("event2")
    g = load_map(p)
    assert g.log_odds.shape == w.grid.log_odds.shape
    assert map_path("/some/where/room.yaml") == "/some/where/room.yaml"


def test_unknown_world_reference_is_a_one_line_error_naming_the_key() -> None:
    with pytest.raises(UserError, match=r"slam.map = 'world:nowhere': no shipped world "
                                        r"'nowhere' \(shipped: event1, event2, event3, event4"):
        map_path("world:nowhere")
    with pytest.raises(UserError, match="no shipped world ''"):
        map_path("world:")
