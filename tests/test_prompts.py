"""The prompt views: the "blobs" profile reads the raster into entities that match the scene."""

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
    out = {}
    for line in view.split("\n"):
        head, body = line.split(": ", 1)
        out[head] = [(w, int(a), int(b)) for w, a, b in re.findall(r"(\w+) (\d+),(\d+)", body)]
    return out


def _near(truth, listed) -> bool:
    return len(truth) == len(listed) and all(
        min((math.dist((x / CELL_PX, y / CELL_PX), (a, b)) for w, a, b in listed if w == c), default=math.inf) <= TOL
        for c, x, y in truth)


@pytest.mark.parametrize("regime", REGIMES)
def test_blob_view_lists_the_scene_entities_where_they_are(regime):
    hits = 0
    for k in range(20):
        scene = generate_scene(split_seed("test", 4100 + k), regime)
        view = prompts.blob_view(encode_scene(scene))
        got = _listed(view)
        assert list(got) == ["Gripper", "Objects", "Targets", "Obstacles"]
        gx, gy = map(int, re.match(r"Gripper: (\d+),(\d+)\n", view).groups())
        assert math.dist((scene.gripper.x / CELL_PX, scene.gripper.y / CELL_PX), (gx, gy)) <= TOL
        assert _near([(o.color, o.x, o.y) for o in scene.objects], got["Objects"]), view
        hits += _near([(t.color, t.x, t.y) for t in scene.targets], got["Targets"])
        assert ("Obstacles: none" in view) == (not scene.obstacles)
    assert hits >= 19  # a target clipped at the border may sit a little more than TOL off


def test_blob_view_follows_a_teacher_episode():
    """Along a whole episode the carried object stays an object at the gripper, and a placed
    object on a target of another colour stays visible."""
    scene = generate_scene(split_seed("test", 4200), "simple")
    teacher, state = Teacher(scene), initial_state(scene)
    held = 0
    while not state.done:
        view = prompts.blob_view(encode_scene(scene, state))
        got = _listed(view)
        gx, gy = map(int, re.match(r"Gripper: (\d+),(\d+)\n", view).groups())
        assert math.dist((state.gripper[0] / CELL_PX, state.gripper[1] / CELL_PX), (gx, gy)) <= TOL, view
        # every object where the state has it (a held one moves with the gripper), every target in view
        assert _near([(c, x, y) for c, (x, y) in state.objects], got["Objects"]), (state.objects, view)
        assert _near([(t.color, t.x, t.y) for t in scene.targets], got["Targets"]), view
        held += state.held is not None
        state, _ = step(scene, state, teacher.act(state))
    assert held >= 2 and state.objects != initial_state(scene).objects  # carried, then placed


def test_blob_view_of_an_empty_raster_says_so():
    blank = "\n".join(" " * 96 for _ in range(54))
    assert prompts.blob_view(blank) == "Gripper: not seen\nObjects: none\nTargets: none\nObstacles: none"


def test_every_profile_builds_from_the_same_fields():
    scene = generate_scene(split_seed("test", 4300), "complex")
    raster = encode_scene(scene)
    for profile in prompts.PROFILES:
        msgs = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile=profile)
        user = msgs[-1]["content"]
        if profile == "slots-tail":  # the same lines as "slots", what changes each step last
            plain = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots")
            grip, objects, targets, obstacles = prompts.slot_view(raster).split("\n")
            assert user.split("\n") == [f"Instruction: {scene.instruction}", obstacles, targets,
                                         "Previous actions: MOVE(1,2)", objects, grip]
            assert sorted(user.split("\n")) == sorted(set(plain[-1]["content"].split("\n")) - {"Image:"})
        elif profile == "slots-placed":  # slots-tail with the Placed line before the objects
            tail = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots-tail")
            lines = tail[-1]["content"].split("\n")
            assert user.split("\n") == lines[:4] + ["Placed: none"] + lines[4:]
        elif profile == "slots-via":  # slots-tail with the Ways line before the gripper
            tail = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots-tail")
            lines = tail[-1]["content"].split("\n")
            assert user.split("\n") == lines[:-1] + [prompts.via_view(raster)] + lines[-1:]
        elif profile == "slots-next":  # slots-via with the Next line after the history
            via = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots-via")
            lines = via[-1]["content"].split("\n")
            assert user.split("\n") == lines[:4] + ["Next: unknown"] + lines[4:]  # no raster of MOVE(1,2)'s step
            started = prompts.messages(scene.instruction, raster, "actions", profile="slots-next")[-1]["content"]
            assert f"\nNext: {'visit' if scene.plan[0].kind == 'visit' else 'put'} " in started
            assert f"(1 of {len(scene.plan)})\n" in started
        elif profile == "slots-goal":  # slots-next with the goal cell and what cuts a way off
            nxt = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots-next")
            lines = nxt[-1]["content"].split("\n")
            ways = lines.index(prompts.via_view(raster))
            assert user.split("\n") == lines[:ways] + [prompts.via_view(raster, gaps=True)] + lines[ways + 1:]
            started = prompts.messages(scene.instruction, raster, "actions", profile="slots-goal")[-1]["content"]
            assert re.search(r"\nNext: .* \(1 of \d\), to \w+ (object|target) \d+,\d+\n", started), started
        elif profile == "slots-facts":  # slots-goal less its Next line, with the Events and Holding lines
            goal = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots-goal")
            lines = goal[-1]["content"].split("\n")
            assert user.split("\n") == lines[:4] + ["Events: unknown", "Holding: unknown"] + lines[5:]  # no raster of MOVE(1,2)'s step
            started = prompts.messages(scene.instruction, raster, "actions", profile="slots-facts")[-1]["content"]
            assert "\nEvents: none\nHolding: nothing\n" in started
        else:
            assert user.startswith(f"Instruction: {scene.instruction}\nPrevious actions: MOVE(1,2)\nImage:\n")
        assert (msgs[0]["role"] == "system") == (profile == "paper")
    with pytest.raises(ValueError, match="prompt profile"):
        prompts.messages("x", raster, profile="bogus")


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
def test_slot_view_has_a_slot_per_colour_and_the_blob_views_entities(regime):
    for k in range(20):
        scene = generate_scene(split_seed("test", 4400 + k), regime)
        raster = encode_scene(scene)
        blobs, view = _listed(prompts.blob_view(raster)), prompts.slot_view(raster)
        lines = view.split("\n")
        assert [ln.split(":")[0] for ln in lines] == ["Gripper", "Objects", "Targets", "Obstacles"]
        assert lines[0] == prompts.blob_view(raster).split("\n")[0]
        for head, line in (("Objects", lines[1]), ("Targets", lines[2])):
            slots = _slots(line)
            assert list(slots) == ["red", "green", "blue"], line
            assert sorted((w, x, y) for w, pts in slots.items() for x, y in pts) == sorted(blobs[head])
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


def test_slots_and_raster_shows_the_picture_then_the_slot_lines():
    scene = generate_scene(split_seed("test", 4420), "complex")
    raster = encode_scene(scene)
    user = prompts.user_message(scene.instruction, raster, profile="slots+raster")
    shown = user.split("Image:\n", 1)[1]
    assert shown == prompts.class_raster(raster) + "\n" + prompts.slot_view(raster)
    rows = [r for r in prompts.class_raster(raster).split("\n") if r.strip()]
    assert rows and all(r in shown.split("\n") for r in rows)  # every non-blank row verbatim
    assert prompts.user_message(scene.instruction, raster, profile="raster").endswith(prompts.class_raster(raster))
    assert set(prompts.READS) == set(prompts.PROFILES)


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


def test_slots_tail_keeps_an_episodes_fixed_part_as_a_shared_prefix():
    """What the profile is for: two consecutive steps of a teacher episode differ only after the
    targets line (a prefix cache then skips the obstacles and targets), where "slots" differs from
    the previous actions on."""
    from asciivla.core.teacher import Teacher

    scene = generate_scene(split_seed("test", 4301), "complex")
    st = initial_state(scene)
    action = Teacher(scene).act(st)
    nxt, _ = step(scene, st, action)
    before, after = encode_scene(scene, st), encode_scene(scene, nxt)

    def user(raster, actions, profile):
        return prompts.messages(scene.instruction, raster, "actions", actions, profile=profile)[-1]["content"]

    for profile, fixed in (("slots-tail", 3), ("slots", 1)):
        a, b = user(before, (), profile), user(after, (action,), profile)
        shared = len(os.path.commonprefix([a, b]))
        assert a[:shared].count("\n") == fixed, profile  # the lines both steps share, whole


def _placed_truth(scene, state) -> list[tuple[str, str]]:
    """(object, target) colours of every object the simulator has on a target and not in the gripper."""
    from asciivla.core.scene import PLACE_THRESHOLD

    return sorted((c, t.color) for c, p in state.objects for t in scene.targets
                  if c != state.held and math.dist(p, (t.x, t.y)) <= PLACE_THRESHOLD)


def _placed_read(line: str) -> list[tuple[str, str]]:
    assert line.startswith("Placed: ")
    body = line[len("Placed: "):]
    return [] if body == "none" else sorted(tuple(part.split(" on ")) for part in body.split("; "))


def test_placed_line_agrees_with_the_simulator_along_teacher_rollouts():
    """The Placed line is read from the rasters and the episode's own actions; along teacher rollouts of
    multi-clause val scenes it names what the simulator has placed, same-colour placements included."""
    from asciivla.core import dsl

    agree = total = 0
    kinds = {"same": 0, "other": 0}
    for i in range(60):
        scene = generate_scene(split_seed("val", 7_000 + i), ("simple", "complex")[i % 2])
        if sum(g.kind == "place" for g in scene.plan) < 2:
            continue
        teacher, state, acts, frames = Teacher(scene), initial_state(scene), [], []
        while not state.done:
            truth = _placed_truth(scene, state)
            raster = encode_scene(scene, state)
            got = _placed_read(prompts.placed_view(raster, tuple(acts), tuple(frames)))
            frames.append(raster)
            agree += got == truth
            total += 1
            for o, t in truth:
                kinds["same" if o == t else "other"] += 1
            action = teacher.act(state)
            acts.append(dsl.format_action(dsl.parse(action)))
            state = step(scene, state, action)[0]
    assert total >= 100 and min(kinds.values()) >= 10, (total, kinds)
    assert agree / total >= 0.95, (agree, total)


def test_placed_line_leaves_out_what_the_gripper_carries():
    """Carried onto a target the object is not placed yet; after the DROP it is."""
    scene = next(s for s in (generate_scene(split_seed("val", 7_000 + i), "simple") for i in range(200))
                 if s.plan[0].kind == "place" and s.plan[0].obj != s.plan[0].target)
    teacher, state, acts, frames = Teacher(scene), initial_state(scene), [], []
    seen = []
    while not seen or seen[-1][0] != "GRIP(DROP)":  # to the object, PICK, on to the target (detours too), DROP
        action = teacher.act(state)
        acts.append(action)
        frames.append(encode_scene(scene, state))
        state = step(scene, state, action)[0]
        seen.append((action, _placed_read(prompts.placed_view(encode_scene(scene, state), tuple(acts), tuple(frames)))))
    goal = (scene.plan[0].obj, scene.plan[0].target)
    assert seen[-2][0].startswith("MOVE") and "GRIP(PICK)" in acts, seen
    assert all(goal not in placed for _, placed in seen[:-1]) and goal in seen[-1][1], seen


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


def test_slots_via_prompt_is_slots_tail_with_the_ways_before_the_gripper():
    scene = generate_scene(split_seed("val", 7_401), "complex")
    raster = encode_scene(scene)
    tail = prompts.user_message(scene.instruction, raster, "actions", ("MOVE(3,4)",), profile="slots-tail").split("\n")
    via = prompts.user_message(scene.instruction, raster, "actions", ("MOVE(3,4)",), profile="slots-via").split("\n")
    assert via[:-2] == tail[:-1] and via[-1] == tail[-1] and via[-2] == prompts.via_view(raster)
    entries = prompts.route_entries(raster)
    listed = [e for e in entries if e[4] != "straight"]
    body = via[-2][len("Ways: "):]
    assert body == "all straight" if not listed else body.count(";") == len(listed) - 1
    for colour, kind, x, y, way, v in listed:
        assert f"{colour} {kind} {x},{y} " + (f"via {v[0]},{v[1]}" if way == "via" else "no way") in body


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
    assert prompts.next_view("Dance.", encode_scene(generate_scene(split_seed("val", 1), "simple"))) == "Next: unknown"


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


def test_next_line_follows_the_simulators_progress_through_mistakes():
    """The tracked clause is read from the rasters and the previous actions only; along val rollouts of
    multi-clause scenes by a teacher that a third of the time does something else (a MOVE to a random
    entity, a grip) it agrees with the simulator's own progress, out-of-order visits and wrong drops
    included."""
    import random

    rnd = random.Random(0)
    agree = total = advanced = 0
    for i in range(40):
        scene = generate_scene(split_seed("val", 7_100 + i), ("simple", "complex")[i % 2])
        if len(scene.plan) < 2:
            continue
        teacher, state, acts, frames = Teacher(scene), initial_state(scene), [], []
        while not state.done:
            raster = encode_scene(scene, state)
            got = prompts.clause_progress(scene.instruction, raster, tuple(acts), tuple(frames))
            agree += got == state.progress
            total += 1
            advanced += state.progress > 0
            state = _erring_step(rnd, scene, teacher, state, raster, frames, acts)
    assert total >= 150 and advanced >= 50, (total, advanced)
    assert agree / total >= 0.98, (agree, total)
    assert prompts.clause_progress(scene.instruction, raster, tuple(acts), ()) is None  # rasters missing


def test_goal_line_names_the_cell_the_simulators_next_subgoal_needs():
    """The "slots-goal" Next line's entity and cell, read from the rasters and the previous actions only,
    is the one the simulator's state needs next (the clause's object until it is held, then its target)
    along val rollouts of a teacher that a third of the time does something else."""
    import random

    rnd = random.Random(1)
    agree = total = 0
    for i in range(30):
        scene = generate_scene(split_seed("val", 7_300 + i), ("simple", "complex")[i % 2])
        teacher, state, acts, frames = Teacher(scene), initial_state(scene), [], []
        while not state.done:
            raster = encode_scene(scene, state)
            line = prompts.next_view(scene.instruction, raster, tuple(acts), tuple(frames), goal=True)
            if state.progress < len(scene.plan):
                goal = scene.plan[state.progress]
                if goal.kind == "place" and state.held != goal.obj:
                    word, (x, y) = f"{goal.obj} object", state.object_pos(goal.obj)
                else:
                    word = f"{goal.target} target"
                    x, y = next((t.x, t.y) for t in scene.targets if t.color == goal.target)
                m = re.search(r", to (\w+ \w+) (\d+),(\d+)$", line)
                total += 1
                agree += bool(m) and m.group(1) == word and \
                    math.dist((x / CELL_PX, y / CELL_PX), (int(m.group(2)), int(m.group(3)))) <= TOL
            state = _erring_step(rnd, scene, teacher, state, raster, frames, acts)
    assert total >= 150, total
    assert agree / total >= 0.95, (agree, total)


def test_goal_line_says_when_the_clauses_entity_is_not_seen():
    """On undefined scenes the line says "not seen" exactly when the entity the first clause needs first
    is missing from the scene (an absent target of a place clause only shows once its object is held)."""
    missing = 0
    for i in range(30):
        scene = generate_scene(split_seed("val", 7_500 + i), "undefined")
        clause = template_clauses(scene.instruction)[0]
        kind, obj, tgt = clause
        want = obj if kind == "place" else tgt
        there = [o.color for o in scene.objects] if kind == "place" else [t.color for t in scene.targets]
        line = prompts.next_view(scene.instruction, encode_scene(scene, initial_state(scene)), goal=True)
        assert line.endswith(" not seen") == (want not in there), (scene.instruction, line)
        missing += want not in there
    assert missing >= 5, missing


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


def test_slots_goal_prompt_is_slots_next_with_the_goal_and_the_gap():
    scene = generate_scene(split_seed("val", 7_700), "narrow")
    raster = encode_scene(scene, initial_state(scene))
    nxt = prompts.user_message(scene.instruction, raster, profile="slots-next").split("\n")
    goal = prompts.user_message(scene.instruction, raster, profile="slots-goal").split("\n")
    assert len(nxt) == len(goal)
    diff = [(a, b) for a, b in zip(nxt, goal) if a != b]
    assert [a.split(":")[0] for a, _ in diff] == ["Next", "Ways"], diff
    assert diff[0][1].startswith(diff[0][0] + ", ") and "narrow gap" in diff[1][1]
