"""The prompt's parts: the entity lines read the raster into entities that match the scene; each profile is
its parts in order, every part naming what it derives from."""

from __future__ import annotations

import math
import os
import re

import pytest

from asciivla.acting import prompts
from asciivla.core import sim, ways
from asciivla.core.render import encode_scene
from asciivla.core.scene import CELL_PX, REGIMES
from asciivla.core.scenes import generate_scene
from asciivla.core.sim import initial_state, step
from asciivla.core.splits import split_seed
from asciivla.core.wording import template_clauses
from asciivla.core.teacher import Teacher

TOL = 2.0  # action-grid cells: one raster column is 2 cells, so a centre is known to about one


def _listed(view: str) -> dict[str, list[tuple[str, int, int]]]:
    """The slot lines' entities as (colour, x, y), by heading; obstacle boxes as their text."""
    out = {}
    for line in view.split("\n"):
        head, body = line.split(": ", 1)
        if head in ("Objects", "Targets"):
            out[head] = sorted((w, x, y) for w, pts in _slots(line).items() for x, y in pts)
        else:
            out[head] = [] if body in ("none", "not seen") else body.split("; ")
    return out


def _near(truth, listed) -> bool:
    return len(truth) == len(listed) and all(
        min((math.dist((x / CELL_PX, y / CELL_PX), (a, b)) for w, a, b in listed if w == c), default=math.inf) <= TOL
        for c, x, y in truth)


@pytest.mark.parametrize("regime", REGIMES)
def test_slot_view_lists_the_scene_entities_where_they_are(regime):
    hits = 0
    for k in range(20):
        scene = generate_scene(split_seed("test", 4100 + k), regime)
        view = prompts.slot_view(encode_scene(scene))
        got = _listed(view)
        assert list(got) == ["Gripper", "Objects", "Targets", "Obstacles"]
        gx, gy = map(int, re.match(r"Gripper: (\d+),(\d+)\n", view).groups())
        assert math.dist((scene.gripper.x / CELL_PX, scene.gripper.y / CELL_PX), (gx, gy)) <= TOL
        assert _near([(o.color, o.x, o.y) for o in scene.objects], got["Objects"]), view
        hits += _near([(t.color, t.x, t.y) for t in scene.targets], got["Targets"])
        assert ("Obstacles: none" in view) == (not scene.obstacles)
    assert hits >= 19  # a target clipped at the border may sit a little more than TOL off


def test_slot_view_follows_a_teacher_episode():
    """Along a whole episode the carried object stays an object at the gripper, and a placed
    object on a target of another colour stays visible."""
    scene = generate_scene(split_seed("test", 4200), "simple")
    teacher, state = Teacher(scene), initial_state(scene)
    held = 0
    while not state.done:
        view = prompts.slot_view(encode_scene(scene, state))
        got = _listed(view)
        gx, gy = map(int, re.match(r"Gripper: (\d+),(\d+)\n", view).groups())
        assert math.dist((state.gripper[0] / CELL_PX, state.gripper[1] / CELL_PX), (gx, gy)) <= TOL, view
        # every object where the state has it (a held one moves with the gripper), every target in view
        assert _near([(c, x, y) for c, (x, y) in state.objects], got["Objects"]), (state.objects, view)
        assert _near([(t.color, t.x, t.y) for t in scene.targets], got["Targets"]), view
        held += state.held is not None
        state, _ = step(scene, state, teacher.act(state))
    assert held >= 2 and state.objects != initial_state(scene).objects  # carried, then placed


def test_slot_view_of_an_empty_raster_says_so():
    blank = "\n".join(" " * 96 for _ in range(54))
    assert prompts.slot_view(blank) == ("Gripper: not seen\nObjects: red none; green none; blue none\n"
                                        "Targets: red none; green none; blue none\nObstacles: none")


def test_every_profile_builds_from_the_same_fields():
    scene = generate_scene(split_seed("test", 4300), "complex")
    raster = encode_scene(scene)
    assert prompts.PROFILES == ("paper", "ways", "slots-facts") and set(prompts.READS) == set(prompts.PROFILES)
    for profile in prompts.PROFILES:
        msgs = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile=profile)
        user = msgs[-1]["content"]
        if profile == "slots-facts":  # the fixed lines first, the facts of the rasters, then what moves
            grip, objects, targets, obstacles = prompts.slot_view(raster).split("\n")
            assert user.split("\n") == [f"Instruction: {scene.instruction}", obstacles, targets,
                                         "Previous actions: MOVE(1,2)", "Events: unknown", "Holding: unknown",
                                         objects, prompts.via_view(raster, gaps=True), grip]  # no raster of MOVE(1,2)'s step
            started = prompts.messages(scene.instruction, raster, "actions", profile=profile)[-1]["content"]
            assert "\nEvents: none\nHolding: nothing\n" in started
        else:
            shown = raster if profile == "paper" else prompts.ways_view(raster)
            assert user == f"Instruction: {scene.instruction}\nPrevious actions: MOVE(1,2)\nImage:\n{shown}"
        assert (msgs[0]["role"] == "system") == (profile == "paper")
        framed = prompts.user_message(scene.instruction, raster, "frames:1", ("MOVE(1,2)",), (raster,), profile)
        view = prompts.PROFILE_SPECS[profile].view
        assert f"\nEarlier image 1:\n{view(raster)}\n" in framed
        assert prompts.user_message(scene.instruction, raster, "none", profile=profile).count("Previous actions") == 0
    with pytest.raises(ValueError, match="prompt profile"):
        prompts.messages("x", raster, profile="bogus")
    with pytest.raises(ValueError, match="'slots-goal' is retired .* the asciivla commit that shipped it"):
        prompts.messages("x", raster, profile="slots-goal")  # an old adapter's meta.json: told what to do


def test_only_the_instruction_part_reads_the_instruction():
    """Every part says what it derives from, and the instruction's words reach a prompt through one part,
    copied verbatim: a different instruction changes that line and nothing else, in every profile."""
    assert set(prompts.SOURCES) >= {s for part in prompts.PARTS.values() for s in part.sources}
    assert [n for n, part in prompts.PARTS.items() if "instruction verbatim" in part.sources] == ["instruction"]
    assert prompts.EARLIER_RASTERS == ("slots-facts",)
    scene = generate_scene(split_seed("test", 4302), "simple")
    raster = encode_scene(scene)
    for profile in prompts.PROFILES:
        a = prompts.user_message(scene.instruction, raster, "actions", profile=profile).split("\n")
        b = prompts.user_message("Do something else entirely.", raster, "actions", profile=profile).split("\n")
        assert a[0] != b[0] and a[1:] == b[1:], profile


def test_history_entry_canonicalises_parsable_actions_only():
    assert prompts.history_entry("MOVE( 3, 4 )") == "MOVE(3,4)"
    assert prompts.history_entry("move(3,4)") == "move(3,4)"  # the DSL is case-sensitive: kept raw
    assert prompts.history_entry("  nonsense \n") == "nonsense"
    assert prompts.history_entry(None) == ""


def _slots(line: str) -> dict[str, list[tuple[int, int]]]:
    body = line.split(": ", 1)[1]
    out = {}
    for part in body.split("; "):
        word, _, rest = part.partition(" ")
        out[word] = [] if rest == "none" else [tuple(map(int, p.split(","))) for p in rest.split(" ")]
    return out


@pytest.mark.parametrize("regime", REGIMES)
def test_slot_view_has_a_slot_per_colour_and_every_blob_of_the_raster(regime):
    for k in range(20):
        scene = generate_scene(split_seed("test", 4400 + k), regime)
        raster = encode_scene(scene)
        grip, objects, targets, _, _ = prompts._read_blobs(raster)
        view = prompts.slot_view(raster)
        lines = view.split("\n")
        assert [ln.split(":")[0] for ln in lines] == ["Gripper", "Objects", "Targets", "Obstacles"]
        assert lines[0] == f"Gripper: {grip[0]},{grip[1]}"
        for line, found in ((lines[1], objects), (lines[2], targets)):
            slots = _slots(line)
            assert list(slots) == ["red", "green", "blue"], line
            assert sorted((w, x, y) for w, pts in slots.items() for x, y in pts) == sorted((w, x, y) for y, x, w in found)
        missing = scene.meta.get("missing", []) if regime == "undefined" else []
        for name in missing:  # "red object" / "blue target": the instruction names it, the raster has none
            colour, kind = name.split(" ")
            assert _slots(lines[1 if kind == "object" else 2])[colour] == [], (name, view)
        if regime == "simple":
            assert all(_slots(lines[1])[o.color] for o in scene.objects)


def test_slot_view_marks_border_walls_and_closed_rings():
    walls = closed = 0
    for k in range(30):
        scene = generate_scene(split_seed("test", 4500 + k), "blocked")
        obstacles = prompts.slot_view(encode_scene(scene)).split("\n")[3]
        barrier = next(o for o in scene.obstacles if o.role == "barrier")
        if barrier.kind == "rect":  # a straight wall across the workspace: it meets two borders
            walls += 1
            assert re.search(r"edge (top|bottom|left|right)\+", obstacles), obstacles
        else:
            closed += " closed" in obstacles
    assert walls >= 10 and closed >= 3
    scene = generate_scene(split_seed("test", 4500), "simple")  # three solid blobs out in the open
    line = prompts.slot_view(encode_scene(scene)).split("\n")[3]
    blobs = line.removeprefix("Obstacles: ").split("; ")
    assert len(blobs) == len(scene.obstacles) == 3, line
    assert not any(" closed" in b for b in blobs), line
    assert not any(" edge " in b for b in blobs), line
    blank = "\n".join(" " * 96 for _ in range(54))
    assert prompts.slot_view(blank) == ("Gripper: not seen\nObjects: red none; green none; blue none\n"
                                        "Targets: red none; green none; blue none\nObstacles: none")


@pytest.mark.parametrize("regime", REGIMES)
def test_class_raster_gives_back_the_exact_raster_along_an_episode(regime):
    """The "raster" view is lossless: every raster of a teacher episode comes back byte for byte."""
    scene = generate_scene(split_seed("test", 4400 + REGIMES.index(regime)), regime)
    st, teacher = initial_state(scene), Teacher(scene)
    for _ in range(12):
        raster = encode_scene(scene, st)
        view = prompts.class_raster(raster)
        assert len(view) < len(raster) and not any(c in view for c in "-|/\\")
        assert prompts.full_raster(view) == raster
        if st.done:
            break
        st, _ = step(scene, st, teacher.act(st))


def test_full_raster_refuses_a_view_of_another_size():
    raster = encode_scene(generate_scene(split_seed("test", 4410), "simple"))
    view = prompts.class_raster(raster)
    with pytest.raises(ValueError, match="54 rows"):
        prompts.full_raster(view + "\n")
    with pytest.raises(ValueError, match="96 characters"):
        prompts.full_raster(view.replace("\n", "\n" + " " * 97, 1))


def test_ways_profile_shows_the_raster_then_slots_with_way_points():
    scene = generate_scene(split_seed("test", 4421), "complex")
    raster = encode_scene(scene)
    shown = prompts.user_message(scene.instruction, raster, profile="ways").split("Image:\n", 1)[1]
    assert shown.startswith(prompts.class_raster(raster) + "\n")
    obstacles = shown.split("Obstacles: ", 1)[1].split("; ")
    listed_ways = ways.way_points(raster)
    assert len(obstacles) == len(listed_ways) == len(prompts.slot_view(raster).split("Obstacles: ", 1)[1].split("; "))
    for text, pts in zip(obstacles, listed_ways):
        expected = " ".join(f"{x},{y}" for x, y in pts) if pts else "none"
        assert text.split(" ways ", 1)[1] == expected


def test_way_points_lie_off_the_box_where_the_gripper_fits():
    from asciivla.core.scene import GRIPPER_RADIUS, grid_to_px

    n_pts = 0
    for i in range(12):
        scene = generate_scene(split_seed("test", 4430 + i), "complex")
        raster = encode_scene(scene)
        boxes = prompts.slot_view(raster).split("Obstacles: ", 1)[1].split("; ")
        for box, pts in zip(boxes, ways.way_points(raster)):
            xs, ys = box.split(" ")[0].split(",")
            x0, x1 = map(int, xs.split("-"))
            y0, y1 = map(int, ys.split("-"))
            for x, y in pts:
                n_pts += 1
                assert x in (x0 - ways.WAY_CELLS, x1 + ways.WAY_CELLS)
                assert y in (y0 - ways.WAY_CELLS, y1 + ways.WAY_CELLS)
                assert 0 <= x < 192 and 0 <= y < 108
                # the real obstacles (not just their raster cells) leave room for the gripper there
                assert not sim.swept_collides(scene, grid_to_px(x, y), grid_to_px(x, y), GRIPPER_RADIUS)
    assert n_pts > 40


def test_blocked_marks_the_entities_behind_an_obstacle_only():
    from asciivla.core.ascii import OBSTACLE, cells_from_raster

    scene = generate_scene(split_seed("test", 4450), "simple")
    cells = cells_from_raster(encode_scene(scene)).copy()
    cells[:, :] = 0
    cells[20:34, 40:44] = OBSTACLE  # a wall across raster columns 40-43 (grid x 80-87), rows 20-33
    assert ways.straight_way_blocked(cells, (40, 54), (130, 54))  # straight through the wall
    assert not ways.straight_way_blocked(cells, (40, 54), (40, 100))  # beside it, far off
    assert not ways.straight_way_blocked(cells, (40, 10), (130, 10))  # above it, 20 grid cells clear
    assert ways.straight_way_blocked(cells, (40, 36), (130, 36))  # 45 px above its top cells' centres
    assert not ways.straight_way_blocked(cells, (40, 34), (130, 34))  # 65 px above them: clear


def test_slots_facts_keeps_an_episodes_fixed_part_as_a_shared_prefix():
    """Two consecutive steps of a teacher episode differ only after the targets line (a prefix cache then
    skips the instruction, obstacles and targets), where "paper" differs from the previous actions on."""
    from asciivla.core.teacher import Teacher

    scene = generate_scene(split_seed("test", 4301), "complex")
    st = initial_state(scene)
    action = Teacher(scene).act(st)
    nxt, _ = step(scene, st, action)
    before, after = encode_scene(scene, st), encode_scene(scene, nxt)

    def user(raster, actions, frames, profile):
        return prompts.messages(scene.instruction, raster, "actions", actions, frames, profile=profile)[-1]["content"]

    for profile, fixed in (("slots-facts", 3), ("paper", 1)):
        a, b = user(before, (), (), profile), user(after, (action,), (before,), profile)
        shared = len(os.path.commonprefix([a, b]))
        assert a[:shared].count("\n") == fixed, profile  # the lines both steps share, whole


def _via_states(n_scenes: int = 12):
    """(scene, state, raster) along A* teacher rollouts of complex val scenes."""
    for i in range(n_scenes):
        scene = generate_scene(split_seed("val", 7_400 + i), "complex")
        teacher, state = Teacher(scene), initial_state(scene)
        while not state.done:
            yield scene, state, encode_scene(scene, state)
            state = step(scene, state, teacher.act(state))[0]


def test_via_line_lists_the_shields_detour_for_each_entity_the_straight_way_misses():
    """Each routed entity of the Ways line is what the safety shield reads off the same raster: a
    "straight" one passes its MOVE (or the gripper is already there), a "via" one is detoured and its via
    point passes; the via point almost always keeps clear of the true obstacles too (the shield's margin
    covers most of the raster's quantisation; the via teacher checks each one in the simulator)."""
    from asciivla.core.scene import grid_to_px
    from asciivla.core.shield import Shield

    shield, kinds, clear = Shield(), {"straight": 0, "via": 0, "none": 0}, 0
    for scene, state, raster in _via_states():
        for colour, kind, x, y, way, via in prompts.route_entries(raster):
            kinds[way] += 1
            if way == "straight":
                near = math.dist(state.gripper, grid_to_px(x, y)) <= prompts.ROUTE_REACH + 15  # the read gripper is off by a few px
                assert near or shield.decide(raster, f"MOVE({x},{y})").kind == "pass", (scene.seed, colour, kind)
            elif way == "via":
                assert shield.decide(raster, f"MOVE({x},{y})").kind == "detour", (scene.seed, colour, kind)
                assert shield.decide(raster, f"MOVE({via[0]},{via[1]})").kind == "pass", (scene.seed, via)
                clear += not sim.swept_collides(scene, state.gripper, grid_to_px(*via), scene.gripper.radius)
    assert kinds["via"] >= 30 and kinds["straight"] >= 30, kinds
    assert clear >= 0.98 * kinds["via"], (clear, kinds)  # 583 of 587 on these scenes: the via teacher checks


def test_via_line_without_a_gripper_in_the_raster_routes_nothing():
    scene = generate_scene(split_seed("val", 7_402), "complex")
    raster = encode_scene(scene).replace("@", " ")
    assert all(e[4] == "straight" for e in prompts.route_entries(raster))
    assert prompts.via_view(raster) == "Ways: all straight"


def test_template_grammar_reads_every_template_and_connector():
    """Every clause template in every position and every connector reads back as the plan it was made
    from: one colour a visit, two a place (object first)."""
    import numpy as np

    from asciivla.core.scenes import CONNECTORS, PLACE_TEMPLATES, VISIT_TEMPLATES, compose_instruction, sample_plan

    rng = np.random.default_rng(0)
    seen_templates, seen_connectors = set(), set()
    for _ in range(400):
        plan = sample_plan(rng)
        text = compose_instruction(plan, rng)
        seen_templates |= {t for t in (*VISIT_TEMPLATES, *PLACE_TEMPLATES) if t.split(" {")[0] in text.lower()}
        seen_connectors |= {c for c in CONNECTORS if c.lower() in text.lower()}
        assert template_clauses(text) == tuple(
            (g.kind, g.obj, g.target) for g in plan), text
    assert len(seen_connectors) == len(CONNECTORS) and len(seen_templates) >= 10
    assert template_clauses("Dance.") is None  # a clause with no colour: not followed


def _erring_step(rnd, scene, teacher, state, raster, frames, acts):
    """One step of a teacher that a third of the time does something else (a MOVE to a random entity, a
    grip); the raster and the canonical action are appended to the episode's `frames` and `acts`."""
    from asciivla.core import dsl

    if rnd.random() < 1 / 3:
        e = rnd.choice([*scene.objects, *scene.targets])
        action = rnd.choice([f"MOVE({int(e.x // CELL_PX)},{int(e.y // CELL_PX)})", "GRIP(PICK)", "GRIP(DROP)"])
    else:
        action = teacher.act(state)
    frames.append(raster)
    acts.append(dsl.format_action(dsl.parse(action)))
    return step(scene, state, action)[0]


def test_holding_and_put_events_follow_the_simulator_through_mistakes():
    """Along teacher episodes that err a third of the time (MOVEs to random entities, grips anywhere), the
    Holding line names the object the simulator's gripper holds, and each DROP adds the event the
    simulator's state shows: "put" on the target the object now sits on, else "dropped"."""
    import random

    from asciivla.core.scene import PLACE_THRESHOLD

    rnd, checked, wrong = random.Random(0), 0, []
    for i in range(40):
        scene = generate_scene(split_seed("val", 7_500 + i), ("simple", "complex")[i % 2])
        teacher, state, frames, acts = Teacher(scene), initial_state(scene), [], []
        while not state.done and len(acts) < 30:
            raster = encode_scene(scene, state)
            state = _erring_step(rnd, scene, teacher, state, raster, frames, acts)
            now = encode_scene(scene, state)
            events, held = prompts.episode_events(now, tuple(acts), tuple(frames))
            checked += 1
            if held != state.held:
                wrong.append((scene.seed, acts[-1], held, state.held))
            if acts[-1] == "GRIP(DROP)" and events and events[-1][0] in ("put", "dropped"):
                obj = events[-1][1]
                pos = dict(state.objects).get(obj)
                on = [t.color for t in scene.targets if pos is not None and math.dist(pos, (t.x, t.y)) <= PLACE_THRESHOLD]
                if (events[-1][0] == "put") != bool(on) or (on and events[-1][2] not in on):
                    wrong.append((scene.seed, events[-1], on))
    assert checked >= 300 and len(wrong) <= checked // 50, wrong


def test_ways_line_tells_a_narrow_gap_from_a_wall():
    """ "no way (narrow gap)" on the narrow regime's scenes, "no way (blocked)" on the blocked regime's:
    a point's way over the raster's free floor tells them apart."""
    verdict = {"narrow": [], "blocked": []}
    for regime in verdict:
        for i in range(25):
            scene = generate_scene(split_seed("val", 7_600 + i), regime)
            line = prompts.via_view(encode_scene(scene, initial_state(scene)), gaps=True)
            assert "no way" in line, line
            verdict[regime].append("no way (narrow gap)" in line and "no way (blocked)" not in line)
    assert sum(verdict["narrow"]) >= 24 and sum(verdict["blocked"]) <= 1, verdict
    reach = generate_scene(split_seed("val", 7_600), "simple")
    assert "no way" not in prompts.via_view(encode_scene(reach, initial_state(reach)), gaps=True)


