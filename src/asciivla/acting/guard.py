"""Progress guard: the deployed controller never takes the same MOVE from the same place twice.

Under the shield the default controller lost most of its reachable episodes to the step limit by
repeating one MOVE while nothing changed (a MOVE to where the gripper already is, or one the shield
detours to the same waypoint every time). The guard reads only what the controller sees: the gripper's
place in the raster (`shield.find_gripper`, to the raster cell) and how many GRIPs the action history
holds. When a proposed MOVE was already proposed from that place with as many grips behind it, the
decision is taken again among the model's other candidates (`alternatives` of a policy that has them,
e.g. `policies.hf.HFPolicy`): its best-scoring other MOVE whose target lies at least `AWAY_PX` from the
gripper and from every MOVE target already tried from here. Only a MOVE: a grip offered instead re-picked
the object just placed (val, the first version of this guard), and a MOVE a cell away changes nothing
either. A policy without alternatives runs unguarded. The shield, after it, stays the safety layer.

The search is bounded: an episode gets `MAX_SEARCHES` of them; a repeat after that ends it in a guard
stop, no motion (a controller going round in circles waits for a person). On val (increment 20,
deployed, held-out wording, 250 episodes) 179 of 180 successes had needed at most 3 replacements, and the
episodes with more were timeouts that held 57 % of all steps; the bound cuts 94 of 217 searches.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field

from ..core import dsl
from ..core.ascii import cells_from_raster
from ..core.scene import CELL_PX, grid_to_px
from ..core.shield import find_gripper

PLACE_PX = 2 * CELL_PX  # one raster cell of the 96x54 raster: the resolution at which "the same place" is read
AWAY_PX = 2 * PLACE_PX  # how far from the gripper and from the tried targets a replacement MOVE must lead
MAX_SEARCHES = 3  # searches for another MOVE per episode; the next repeat is a guard stop


@dataclass(frozen=True)
class GuardEvent:
    """The guard replaced `proposed` (a MOVE tried from this place before) by `chosen`, or, with
    `chosen` None, stopped the episode (its searches spent: `MAX_SEARCHES`)."""

    proposed: str
    chosen: str | None
    tried: tuple[str, ...]  # every MOVE already proposed from this place

    @property
    def stop(self) -> bool:
        return self.chosen is None

    def record(self) -> dict:
        return {"proposed": self.proposed, "tried": list(self.tried),
                **({"stop": True} if self.stop else {"chosen": self.chosen})}


@dataclass
class EpisodeGuard:
    """The places and MOVEs of one episode so far, and the searches it has made."""

    tried: dict[tuple, list[str]] = field(default_factory=dict)
    searches: int = 0

    @staticmethod
    def place(raster: str, actions: tuple[str, ...]) -> tuple | None:
        """Where the controller is, as it can see it: the gripper's raster cell and the grips done."""
        g = find_gripper(cells_from_raster(raster))
        if g is None:
            return None
        grips = sum(a.startswith("GRIP(") for a in actions)
        return int(g[0] // PLACE_PX), int(g[1] // PLACE_PX), grips

    def repeated(self, raster: str, actions: tuple[str, ...], proposed: str) -> tuple[tuple, list[str]] | None:
        """(place, MOVEs tried there) when `proposed` is a MOVE already tried from this place, else None
        (and the proposal is remembered)."""
        if not proposed.startswith("MOVE("):
            return None
        key = self.place(raster, actions)
        if key is None:
            return None
        seen = self.tried.setdefault(key, [])
        if proposed in seen:
            return key, list(seen)
        seen.append(proposed)
        return None

    def chose(self, key: tuple, action: str) -> None:
        if action.startswith("MOVE(") and action not in self.tried[key]:
            self.tried[key].append(action)

    @staticmethod
    def acceptable(raster: str, tried: list[str]):
        """The predicate a replacement must pass: a MOVE whose target is `AWAY_PX` or more from the
        gripper (as the raster shows it) and from every target in `tried`."""
        g = find_gripper(cells_from_raster(raster))
        points = [grid_to_px(m.x, m.y) for m in map(_move, tried) if m is not None] + ([g] if g is not None else [])

        def ok(action: str) -> bool:
            m = _move(action)
            if m is None:
                return False
            x, y = grid_to_px(m.x, m.y)
            return all(math.hypot(x - px, y - py) >= AWAY_PX for px, py in points)

        return ok


def _move(text: str) -> dsl.Move | None:
    """The MOVE `text` parses to (the DSL's own parser), else None."""
    act, _ = dsl.try_parse(text)
    return act if isinstance(act, dsl.Move) else None


def guard_batch(policy, guards: list[EpisodeGuard], obs: list, raws: list[str]) -> list[GuardEvent | None]:
    """Check every proposal of one lockstep batch; where one repeats, ask the policy for its best other
    candidate (one batched `alternatives` call) and put it in `raws` in place; where the episode has
    had its `MAX_SEARCHES`, the event is a stop (the caller ends the episode, no motion). Returns each
    row's event."""
    events: list[GuardEvent | None] = [None] * len(raws)
    alternatives = getattr(policy, "alternatives", None)
    if alternatives is None:
        return events
    hits = []
    said = [dsl.note_and_action(raw) for raw in raws]  # (the model's note or None, the action text)
    for i, (g, ob) in enumerate(zip(guards, obs)):
        found = g.repeated(ob.ascii, ob.actions, said[i][1])
        if found is None:
            continue
        if g.searches >= MAX_SEARCHES:
            events[i] = GuardEvent(said[i][1], None, tuple(found[1]))
            continue
        g.searches += 1
        hits.append((i, *found))
    if not hits:
        return events
    # the repeated proposal last: a policy that searches only the latest avoided actions searches it
    avoid = [[t for t in tried if t != said[i][1]] + [said[i][1]] for i, _, tried in hits]
    others = alternatives([obs[i] for i, _, _ in hits], avoid,
                          [EpisodeGuard.acceptable(obs[i].ascii, tried) for i, _, tried in hits])
    for (i, key, tried), other in zip(hits, others):
        if other is None:
            continue
        guards[i].chose(key, other)
        events[i] = GuardEvent(said[i][1], other, tuple(tried))
        note = said[i][0]
        raws[i] = f"{note}\n{other}" if note else other  # the model's note stays with the action that runs
    return events

