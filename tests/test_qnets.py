"""The Q-networks' inputs: the egocentric view the default network reads."""

import numpy as np
import torch

from goalgebra.core.env import PickUpObjEnv
from goalgebra.values.qnets import egocentric


def test_egocentric_view_turns_with_the_agent():
    """An object one cell ahead of the agent is straight above the centre whichever way the
    agent faces; one cell to its right is right of the centre."""
    env = PickUpObjEnv(num_distractors=0)
    env.reset(seed=0)
    target = next(o for o in (env.grid.get(x, y) for x in range(7) for y in range(7))
                  if o is not None and o.type != "wall")
    env.grid.set(*target.cur_pos, None)
    env.room_grid[0][0].objs = [target]
    center = 5  # 2 * 7 - 3 = 11 cells across

    def view_with_object_at(x, y):
        target.cur_pos = (x, y)
        env._static = env._encode_room()  # the room encoding is built from its objects
        return egocentric(torch.as_tensor(env.gen_obs()[None]))

    for d, (dx, dy) in enumerate([(1, 0), (0, 1), (-1, 0), (0, -1)]):
        env.agent_pos, env.agent_dir = (3, 3), d
        wall, kind = view_with_object_at(3 + dx, 3 + dy)
        assert kind[0, center - 1, center] >= 0 and (kind[0] >= 0).sum() == 1
        assert not wall[0, center - 1, center] and wall[0, 0].all()
        right = (-dy, dx)  # minigrid's y axis points down
        _, kind = view_with_object_at(3 + right[0], 3 + right[1])
        assert kind[0, center, center + 1] >= 0


def test_egocentric_view_is_the_room_turned_cell_by_cell():
    """Against a hand rotation: view cell (row r, column c) shows the room cell r' = reach - r
    ahead of the agent and c' = c - reach to its right (right of facing (dx, dy) is (-dy, dx)
    with minigrid's y axis down); beyond the room's edge, a wall."""
    import numpy as np

    from goalgebra.core.algebra import GOALS
    from goalgebra.core.rollout import RoomBatch

    rooms = RoomBatch(1, num_distractors=4)
    obs = []
    for seed in range(40):
        rooms.reset_room(0, seed)
        obs.append(rooms.obs[0].copy())
    wall, kind = egocentric(torch.as_tensor(np.stack(obs)))
    names = {"wall": 2, "ball": 6, "key": 5, "box": 7}
    colours = ["red", "green", "blue", "purple", "yellow", "grey"]
    for i, o in enumerate(obs):
        (ax, ay), = np.argwhere(o[..., 0] == 10)
        dx, dy = [(1, 0), (0, 1), (-1, 0), (0, -1)][o[ax, ay, 2]]
        for r in range(11):
            for c in range(11):
                ahead, right = 5 - r, c - 5
                x, y = ax + ahead * dx - right * dy, ay + ahead * dy + right * dx
                if not (0 <= x < 7 and 0 <= y < 7):
                    assert wall[i, r, c] and kind[i, r, c] == -1
                    continue
                code, colour = o[x, y, 0], o[x, y, 1]
                assert bool(wall[i, r, c]) == (code == names["wall"])
                types = {v: k for k, v in names.items() if k != "wall"}
                expected = GOALS.index((colours[colour], types[code])) if code in types else -1
                assert kind[i, r, c] == expected


def test_values_of_the_goals_present_match_every_goals_and_so_do_the_actions():
    """Given the goals present in each room, LearnedValues evaluates those goals only: their
    values are the full evaluation's, the rest are zeros, and the composed policy picks the
    same action in every room for every task (the full evaluation is the oracle)."""
    from goalgebra.core.algebra import CONJUNCTIONS, EXTENDED, VALUE_FUNCTIONS, as_expr
    from goalgebra.core.rollout import RoomBatch
    from goalgebra.values.compose import compose, greedy_actions
    from goalgebra.values.dqn import Learner
    from goalgebra.values.qnets import LearnedValues, SharedQNetwork

    torch.manual_seed(0)
    net = SharedQNetwork(11 ** 2, len(VALUE_FUNCTIONS), 64)
    values = LearnedValues([Learner(list(VALUE_FUNCTIONS), net, net, None)])
    for distractors in (1, 4):
        rooms = RoomBatch(24, num_distractors=distractors)
        for i in range(24):
            rooms.reset_room(i, seed=100 * distractors + i, task=CONJUNCTIONS[i % 18])
        present = rooms.present.copy()
        assert present.any(1).all() and not present.all(1).any()
        full, some = values(rooms.obs), values(rooms.obs, present)
        for name in VALUE_FUNCTIONS:
            torch.testing.assert_close(some[name][present], full[name][present])
            assert (some[name][~present] == 0).all()
        wanted = {"pickup_key", "MIN"}  # asked for some: those are the same values
        for name, q in values(rooms.obs, present, wanted).items():
            assert name in wanted
            torch.testing.assert_close(q[present], full[name][present])
        for task in CONJUNCTIONS + EXTENDED:
            expr = as_expr(task)
            assert torch.equal(greedy_actions(compose(expr, some), present),
                               greedy_actions(compose(expr, full), present)), task


def test_values_at_equal_the_dense_pass_in_every_kind_of_room_and_follow_the_weights():
    """values_at (the first layer by parts: from a table of wall terms in rooms walled at their
    border, from the egocentric view otherwise) equals forward, the dense pass, for every goal
    present, for some of them and for some asked twice, every head asked: in drawn rooms, in
    the same rooms given as their view, in rooms with a wall inside, and after the weights
    change in place (an update)."""
    from goalgebra.core.algebra import CONJUNCTIONS, VALUE_FUNCTIONS
    from goalgebra.core.rollout import RoomBatch
    from goalgebra.values.dqn import adam
    from goalgebra.values.qnets import SharedQNetwork, egocentric

    torch.manual_seed(1)
    rooms = RoomBatch(40, num_distractors=4)
    inner = range(1, rooms.size - 1)
    net = SharedQNetwork((2 * rooms.size - 3) ** 2, len(VALUE_FUNCTIONS), 32)
    rng = np.random.default_rng(1)
    for i in range(40):
        rooms.reset_room(i, seed=7 + i, task=CONJUNCTIONS[i % 18])
    rooms.step(np.arange(40), rng.integers(0, 3, size=40))  # agents turned and moved
    obs = torch.as_tensor(rooms.obs.copy())
    walled = obs.clone()
    for i in range(0, 40, 2):  # a wall on an empty inner cell of every other room
        x, y = next((x, y) for x in inner for y in inner if walled[i, x, y, 0] == 1)
        walled[i, x, y] = torch.tensor([2, 5, 0])
    heads = [3, 9, 0]
    present = torch.nonzero(torch.as_tensor(rooms.present), as_tuple=True)
    some = (present[0][::2], present[1][::2])  # rows not asked: no goal-kind term to them
    twice = (torch.cat([present[0], present[0][:5]]), torch.cat([present[1], present[1][:5]]))
    for o in (obs, egocentric(obs), walled):
        for rows, goals in (present, some, twice):
            with torch.no_grad():
                dense = net(o, rows, goals)[:, heads]
            torch.testing.assert_close(net.values_at(o, rows, goals, heads), dense)
    rows, goals = present
    optimizer = adam(net.parameters(), lr=0.1)  # fused: weights change, versions do not
    for _ in range(2):
        optimizer.zero_grad()
        net(obs, rows, goals).square().mean().backward()
        optimizer.step()
        with torch.no_grad():
            dense = net(obs, rows, goals)[:, heads]
        torch.testing.assert_close(net.values_at(obs, rows, goals, heads), dense)
    with torch.no_grad():  # the weight alone changes, the bias stays
        net.body[0].weight.mul_(0.5)
        dense = net(obs, rows, goals)[:, heads]
    torch.testing.assert_close(net.values_at(obs, rows, goals, heads), dense)
    net.requires_grad_(False)  # frozen, as values_of loads a run: changed only in place
    for change in (lambda w: w.mul_(0.5), lambda w: w.copy_(torch.randn_like(w))):
        with torch.no_grad():
            change(net.body[0].weight)
            change(net.body[0].bias)
            dense = net(obs, rows, goals)[:, heads]
        torch.testing.assert_close(net.values_at(obs, rows, goals, heads), dense)
    replaced = net.body[0].weight
    net.body[0].weight = torch.nn.Parameter(torch.randn_like(replaced), requires_grad=False)
    with torch.no_grad():
        while net.body[0].weight._version < replaced._version:  # the same counter as the old
            net.body[0].weight.add_(0)
        dense = net(obs, rows, goals)[:, heads]
    assert net.body[0].weight._version == replaced._version
    torch.testing.assert_close(net.values_at(obs, rows, goals, heads), dense)
