"""Hand-made mutants of the core modules, each run against the tests that should catch it.

Each mutant replaces one exact piece of source (found exactly once) by a wrong one, runs
its test files with ``pytest -x`` and restores the file: "killed" when a test fails,
"survived" when all pass. Run it in a copy of the repository, never in a working tree you
are editing (a kill mid-run leaves one file mutated):

    git clone -q . /tmp/mut && cd /tmp/mut && ../path/to/.venv/bin/python \\
        benchmarks/mutate_by_hand.py [--only PREFIX] [--out mutants.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ENV, EXACT = "goalgebra/core/env.py", "goalgebra/values/exact.py"
VALUES, DQN = "goalgebra/values/compose.py", "goalgebra/values/dqn.py"
FINETUNE, SERIAL = "goalgebra/translators/finetune.py", "goalgebra/experiments/records.py"
ROOMS, T_ROOMS = "goalgebra/core/rollout.py", ["tests/test_rooms.py"]
T_ENV = ["tests/test_env.py", "tests/test_rollout.py", "tests/test_exact.py"]
T_EXACT = ["tests/test_exact.py", "tests/test_rollout.py"]
T_VALUES = ["tests/test_exact.py", "tests/test_rollout.py", "tests/test_feedback.py"]
T_DQN = ["tests/test_dqn.py"]
T_SOLVED = ["tests/test_finetune.py", "tests/test_phrase.py"]
T_SERIAL = ["tests/test_records.py"]
STAGES, SEQUENCES = "goalgebra/values/stages.py", "goalgebra/core/sequences.py"
ALGEBRA, T_SEQ = "goalgebra/core/algebra.py", ["tests/test_sequences.py"]
QNETS, T_QNETS = "goalgebra/values/qnets.py", ["tests/test_qnets.py"]
REPRODUCE = "goalgebra/experiments/reproduce.py"
EXECUTOR, POINTER = "goalgebra/experiments/executor.py", "goalgebra/translators/pointer.py"
PRETRAIN = "goalgebra/translators/pretrain.py"
T_WAITS = ["tests/test_executor.py::test_a_job_waits_for_the_job_that_makes_its_inputs"]
T_KEPT = ["tests/test_pointer.py::test_a_frozen_encoder_reads_a_mission_once_until_a_weight_"
          "is_written"]
T_DOCSTRINGS = ["tests/test_pretrain.py::test_docstrings_come_in_ast_walks_order_from_every_"
                "statement_list"]
PHRASE, READING = "goalgebra/translators/phrase.py", "goalgebra/translators/reading.py"
T_READER = ["tests/test_models.py::test_a_phrase_translator_loaded_for_reading_reads_as_the_"
            "whole_one"]
T_CONTEXT = ("tests/test_phrase.py::test_the_context_head_adds_a_linear_read_of_each_words_"
             "contextual_state")
T_AND = "tests/test_phrase.py::test_and_between_two_noun_phrases_is_refused_not_read_as_or"
T_PHRASE = ["tests/test_phrase.py::test_a_word_no_training_mission_held_is_trusted_only_where_"
            "the_reading_cannot_turn_on_it"]
T_TOGETHER = ["tests/test_seq2seq.py::test_missions_read_together_score_and_read_as_each_"
              "alone"]
T_NOTED = ["tests/test_finetune.py::test_the_words_of_a_mission_read_right_at_once_are_noted"]
DECODING = "goalgebra/translators/decoding.py"
T_WEIGHTS = ["tests/test_serial.py::test_a_folder_refuses_trials_from_other_pretrained_"
             "weights"]
T_STEP = ["tests/test_finetune.py::test_a_step_gives_tied_embeddings_the_gradient_of_the_dense_"
          "lookup", "tests/test_finetune.py::test_bf16_steps_run_the_matrix_products_in_bfloat16_"
          "and_still_learn"]
T_REPRODUCE = [f"tests/test_reproduce.py::test_{name}" for name in (
    "the_presets_hold_the_documented_settings",
    "the_control_is_pretrained_only_when_some_job_fine_tunes_it",
    "a_pretraining_longer_than_asked_is_refused_not_relabelled")]

# (name, file, original, mutant, tests)
MUTANTS = [
    ("values: NOT without Q_MIN", VALUES, 'q["MAX"] + q["MIN"] - compose(arg, q)',
     'q["MAX"] - compose(arg, q)', T_VALUES),
    ("values: AND as max", VALUES, "return torch.minimum(compose(left, q), compose(right, q))",
     "return torch.maximum(compose(left, q), compose(right, q))", T_VALUES),
    ("values: OR as min", VALUES, "return torch.maximum(compose(left, q), compose(right, q))",
     "return torch.minimum(compose(left, q), compose(right, q))", T_VALUES),
    ("values: goal mask inverted", VALUES, "q.masked_fill(~present[:, :, None]",
     "q.masked_fill(present[:, :, None]", T_VALUES),
    ("values: no goal mask", VALUES,
     'masked = q.masked_fill(~present[:, :, None], float("-inf"))', "masked = q", T_VALUES),
    ("values: min over goals", VALUES, "masked.amax(dim=1).argmax(dim=1)",
     "masked.amin(dim=1).argmax(dim=1)", T_VALUES),
    ("exact: undiscounted return counts the last step", EXACT,
     "return rewards.step * (steps - 1) + terminal_reward",
     "return rewards.step * steps + terminal_reward", T_EXACT),
    ("exact: pickup in front takes 2 steps", EXACT, "np.where(face, 1.0, np.inf)",
     "np.where(face, 2.0, np.inf)", T_EXACT),
    ("exact: staying costs one step less", EXACT, "np.repeat((d + 2)[:, :, None, :]",
     "np.repeat((d + 1)[:, :, None, :]", T_EXACT),
    ("exact: left turn as right", EXACT, "steps[:, :, LEFT] = d[:, left] + 2",
     "steps[:, :, LEFT] = d[:, right] + 2", T_EXACT),
    ("exact: forward into the agent's own cell's freedom", EXACT,
     "forward = np.where(free[:, front], ahead", "forward = np.where(free[:, cell], ahead",
     T_EXACT),
    ("exact: moves cost nothing", EXACT, "np.minimum(dist, 1 + best)",
     "np.minimum(dist, best)", T_EXACT),
    ("exact: own goal inverted", EXACT,
     "terminal = np.where(own, task_rewards, self.rewards.rbar_min)",
     "terminal = np.where(~own, task_rewards, self.rewards.rbar_min)", T_EXACT),
    ("exact: worst object instead of best", EXACT,
     "terminal[..., None], self.rewards).max(axis=0)",
     "terminal[..., None], self.rewards).min(axis=0)", T_EXACT),
    ("exact: primitives take MIN where they accept", EXACT,
     "np.stack([q_min, q_max], 1)[:, self._primitive_source, goals]",
     "np.stack([q_max, q_min], 1)[:, self._primitive_source, goals]", T_EXACT),
    ("exact: discounted terminal reward undiscounted", EXACT,
     "+ disc * terminal_reward", "+ terminal_reward", T_EXACT),
    ("exact: never ending not considered", EXACT, "np.where(ends_now, q, np.maximum(q, endless))",
     "q", T_EXACT),
    ("exact: y moves by the x direction", EXACT, "fy = np.clip(ys + _DIRS[ds, 1]",
     "fy = np.clip(ys + _DIRS[ds, 0]", T_EXACT),
    ("env: success rewarded as failure", ENV, "            reward = self.rewards.success",
     "            reward = self.rewards.failure", T_ENV),
    ("env: acceptance test without the bit mask", ENV, "elif self._accepted >> goal & 1:",
     "elif self._accepted >> goal:", T_ENV),
    ("env: a pickup does not end the episode", ENV, "terminated = goal != NO_GOAL",
     "terminated = False", T_ENV),
    ("env: the target always the first accepted kind", ENV,
     "self._place([accepted[self._rand_int(0, len(accepted))]])", "self._place([accepted[0]])",
     T_ENV),
    ("env: any pickup reported a success", ENV,
     '"success": goal != NO_GOAL and bool(self._accepted >> goal & 1)',
     '"success": goal != NO_GOAL', T_ENV),
    ("env: one distractor fewer", ENV, "for _ in range(self.num_distractors)]",
     "for _ in range(self.num_distractors - 1)]", T_ENV),
    ("env: one reachable object is enough", ENV,
     "return all(around(1 << i) & reached", "return any(around(1 << i) & reached",
     T_ENV),
    ("env: the agent's direction not observed", ENV,
     'COLOR_TO_IDX["red"], self.agent_dir)', 'COLOR_TO_IDX["red"], 0)', T_ENV),
    ("env: success reward 2 -> 1", ENV, "success: float = 2.0", "success: float = 1.0", T_ENV),
    ("env: step reward -0.1 -> -0.2", ENV, "step: float = -0.1", "step: float = -0.2", T_ENV),
    ("env: episodes of 40 steps", ENV, "MAX_STEPS = 50", "MAX_STEPS = 40", T_ENV),
    ("rooms: no reachability rejection", ROOMS,
     "if objects_reachable(floor & ~sum(1 << i for i in objects)", "if True or (floor", T_ROOMS),
    ("rooms: objects allowed next to the centre", ROOMS,
     "abs(x - centre) + abs(y - centre) >= 2", "abs(x - centre) + abs(y - centre) >= 1",
     T_ROOMS),
    ("rooms: the agent may face an object", ROOMS, "if (x + dx, y + dy) not in cells:",
     "if True:", T_ROOMS),
    ("rooms: a pickup leaves the object", ROOMS,
     "self.room[slots[picked], fx[picked], fy[picked]] = (EMPTY, 0, 0)", "pass", T_ROOMS),
    ("rooms: walking into objects", ROOMS, "moves = (actions == FORWARD) & (ahead[:, 0] == EMPTY)",
     "moves = (actions == FORWARD) & (ahead[:, 0] != WALL)", T_ROOMS),
    ("rooms: episodes one step longer", ROOMS, "(self.steps[slots] >= self.max_steps)",
     "(self.steps[slots] > self.max_steps)", T_ROOMS),
    ("rooms: the high word first", ROOMS,
     "yield raw & 0xFFFFFFFF\n                yield raw >> 32",
     "yield raw >> 32\n                yield raw & 0xFFFFFFFF", T_ROOMS),
    ("rooms: Lemire without rejection", ROOMS, "while m & 0xFFFFFFFF < threshold:",
     "while False:", T_ROOMS),
    ("rooms together: objects next to the centre", ROOMS,
     "np.abs(x - centre) + np.abs(y - centre) > 1", "np.abs(x - centre) + np.abs(y - centre) > 0",
     T_ROOMS),
    ("rooms together: no reachability check", ROOMS,
     "todo = todo[~_reachable(floor, cells[todo], agent[todo], size) & ~draws.ran_out[todo]]",
     "todo = todo[:0]", T_ROOMS),
    ("rooms together: the agent may face an object", ROOMS,
     "rows = draws.still(todo, rows[is_object[rows, front]])", "rows = rows[:0]", T_ROOMS),
    ("rooms together: the seed's words mixed unhashed", ROOMS,
     "pool[dst] = mix(pool[dst], hashmix(pool[src]))", "pool[dst] = mix(pool[dst], pool[src])",
     T_ROOMS),
    ("rooms together: Lemire without rejection", ROOMS, "if again.any():", "if False:", T_ROOMS),
    ("rooms together: words run out unnoticed", ROOMS, "self.ran_out[rows[out]] = True", "pass",
     T_ROOMS),
    ("solved: 95 of 100 -> 50", FINETUNE, "CHECK_EPISODES, SOLVED_SUCCESSES = 100, 95",
     "CHECK_EPISODES, SOLVED_SUCCESSES = 100, 50", T_SOLVED),
    ("solved: strictly more than needed", FINETUNE, "return wins >= needed, text, wins",
     "return wins > needed, text, wins", T_SOLVED),
    ("solved: always solved by equivalence", FINETUNE,
     "return equivalent(expr, truth), text, 0", "return True, text, 0", T_SOLVED),
    ("solved: confidence never refuses", FINETUNE,
     "translator.confidence(mission) < config.solved_confidence",
     "translator.confidence(mission) < 0", T_SOLVED),
    ("dqn: TD target without gamma", DQN, "reward + config.gamma * v_next", "reward + v_next",
     T_DQN),
    ("dqn: TD target without done masking", DQN,
     "torch.where(terminal, reward, reward + config.gamma * v_next)",
     "reward + config.gamma * v_next", T_DQN),
    ("dqn: double DQN selects with the target net", DQN,
     "best = _without_noops(learner.net(next_view, rows, goals)",
     "best = _without_noops(learner.target(next_view, rows, goals)",
     T_DQN),
    ("dqn: every goal reached pays the task reward", DQN,
     "reward = torch.where(reached[:, None] == goals[:, None], goal_reward, r.rbar_min)",
     "reward = goal_reward", T_DQN),
    ("dqn: accepted goal pays failure", DQN, "r.success, r.failure)", "r.failure, r.success)",
     T_DQN),
    ("dqn: epsilon at its end from the start", DQN,
     "frac = min(1.0, env_steps / config.eps_steps)", "frac = 1.0", T_DQN),
    ("dqn: Q of action 0 instead of the action taken", DQN,
     "taken = actions[:, None, None].expand(", "taken = (0 * actions)[:, None, None].expand(",
     T_DQN),
    ("serial: task-2 reduction from the third task", SERIAL,
     '"task2_reduction": reduction(1)', '"task2_reduction": reduction(2)', T_SERIAL),
    ("serial: last reduction from the one before", SERIAL, "reduction(len(mean) - 1)",
     "reduction(len(mean) - 2)", T_SERIAL),
    ("serial: solved at 0 counted from the second task", SERIAL, "(steps[:, 3:] == 0).mean()",
     "(steps[:, 1:] == 0).mean()", T_SERIAL),
    ("serial: unsolved counts the solved", SERIAL, "int(sum(not s for r in records",
     "int(sum(s for r in records", T_SERIAL),
    ("serial: final zero-shot from the first task", SERIAL, "zero[:, -1].round(3)",
     "zero[:, 0].round(3)", T_SERIAL),
    ("serial: a flat step counted as a dip", SERIAL, "np.sum(np.diff(z) < 0)",
     "np.sum(np.diff(z) <= 0)", T_SERIAL),
    ("rooms: extra distractors ignored", ROOMS,
     "num_distractors + np.arange(num_envs) % (extra_distractors + 1)",
     "num_distractors + 0 * np.arange(num_envs)", T_ROOMS),
    ("stages: planner moves cost nothing", STAGES, "np.minimum(dist, 1 + np.minimum(\n",
     "np.minimum(dist, 0 + np.minimum(\n", T_SEQ),
    ("stages: planner pickup costs nothing", STAGES,
     "np.minimum(dist, 1 + to_go(stage + 1, taken | {o}))",
     "np.minimum(dist, to_go(stage + 1, taken | {o}))", T_SEQ),
    ("stages: planner walks through picked objects' cells never", STAGES,
     "free[list(taken)] = True", "free[list(taken)] = False", T_SEQ),
    ("stages: planner ignores what a stage accepts", STAGES,
     "if o in taken or not accepts[stage][goals[o]]:", "if o in taken:", T_SEQ),
    ("stages: planner picks an object twice", STAGES,
     "if o in taken or not accepts[stage][goals[o]]:", "if not accepts[stage][goals[o]]:",
     T_SEQ),
    ("stages: lookahead ignores the later stages", STAGES,
     "score[rooms, goals] += self._plan(after, stage + 1)[0]", "score[rooms, goals] += 0",
     T_SEQ),
    ("stages: a wrong pickup does not fail", ENV,
     "reward, terminated = self.rewards.failure, True",
     "reward, terminated = self.rewards.failure, False", T_SEQ),
    ("stages: a stage's steps run on into the next", ENV,
     "self.stage, self.stage_steps = self.stage + 1, 0",
     "self.stage, self.stage_steps = self.stage + 1, self.stage_steps", T_SEQ),
    ("stages: 'after' keeps the stated order", SEQUENCES,
     '[match["first"], *rest] if order == "first" else', '[*rest, match["first"]] if order == '
     '"first" else', T_SEQ),
    ("stages: 'then' above 'or'", ALGEBRA, "start: disj (THEN disj)*", "start: conj (THEN conj)*",
     T_SEQ),
    ("jobs: actions not put back in the rows' order", VALUES, "actions[order] = ",
     "actions[:] = ", ["tests/test_feedback.py"]),
    ("jobs: a room keeps the job it had before", ROOMS,
     "running[slot], job_of_slot[slot] = (job, i), job", "running[slot] = (job, i)",
     ["tests/test_feedback.py"]),
    ("values_at: objects left out of the first layer", QNETS,
     "room.index_add_(0, r, w_object.T[c])", "pass", T_QNETS),
    ("values_at: the first heads, not those asked", QNETS, "[heads].flatten(0, 1)",
     "[:len(heads)].flatten(0, 1)", T_QNETS),
    ("values_at's tables: objects left out of the first layer", QNETS,
     "room.index_add_(0, torch.from_numpy(r), torch.from_numpy(w_object.take(at, axis=0)))",
     "pass", T_QNETS),
    ("values_at's tables: kept after the weights change", QNETS,
     "torch.equal(held[1], weight) and", "", T_QNETS),
    ("values_at's tables: a room with a wall inside read as walled at its border", QNETS,
     "if ((codes ==", "if False and ((codes ==", T_QNETS),
    ("values_at's tables: the goal-kind term at another room's view cell", QNETS,
     "w_kind.take(at[mine], axis=0)", "w_kind.take(at[::-1][mine], axis=0)", T_QNETS),
    ("values_at's tables: a goal-kind term for a (room, goal) not asked", QNETS,
     "mine = row >= 0", "mine = row >= -1", T_QNETS),
    ("values_at's tables: a (room, goal) asked twice gets its goal-kind term once", QNETS,
     "if (row_of >= 0).sum() < len(rows):", "if False:", T_QNETS),
    ("values_at's tables: frozen weights kept after an in-place change", QNETS,
     "old[1] is mark[1] and old[2:] == mark[2:]", "old[1] is mark[1]", T_QNETS),
    ("values_at's tables: frozen weights kept after the parameter is replaced", QNETS,
     "old[0] is mark[0] and old[1] is mark[1] and ", "", T_QNETS),
    ("values_at's tables: learning weights taken as frozen", QNETS,
     "frozen = not (first.weight.requires_grad or first.bias.requires_grad)", "frozen = True",
     T_QNETS),
    ("baseline: every row of the batched reading acts on the first job's mission",
     "goalgebra/experiments/baseline.py", "text.index_select(0, rows)",
     "text.index_select(0, rows * 0)",
     ["tests/test_baseline.py::test_reading_all_missions_in_one_batch_acts_on_each_rows_own_"
      "mission"]),
    ("reproduce: the control warm-started from MiniLM alone", REPRODUCE,
     'CONTROL_PRETRAINING if init == "pretrained" else "random"',
     '"minilm" if init == "pretrained" else "random"', T_REPRODUCE),
    ("reproduce: the control never pretrained", REPRODUCE,
     "return bool(config.difficulty_trials) or any(", "return False and any(", T_REPRODUCE),
    ("reproduce: a longer pretraining taken as asked", REPRODUCE,
     "if step > config.pretrain_steps:", "if False:", T_REPRODUCE),
    ("reproduce: the values and the pretraining made whatever the time limit", REPRODUCE,
     "            return fits(time.perf_counter() - start, jobs[k].cost, time_limit)",
     "            return jobs[k].makes is not None or fits(time.perf_counter() - start, "
     "jobs[k].cost, time_limit)",
     ["tests/test_reproduce.py::test_reproduce_on_a_tiny_budget_writes_the_report_and_"
      "resumes"]),
    ("reproduce: a job started before what it reads is made", REPRODUCE,
     "ready=lambda k: jobs[k].needs <= made)", "ready=lambda k: True)",
     ["tests/test_reproduce.py::test_the_values_and_the_pretraining_are_jobs_that_their_"
      "readers_wait_for"]),
    ("reproduce: a folder from before control_feedbacks redrawn with the new default",
     REPRODUCE,
     'preset = {"control_feedbacks": preset.get("feedbacks", ReproduceConfig.feedbacks),',
     'preset = {"control_feedbacks": ReproduceConfig.control_feedbacks,',
     ["tests/test_plots.py::test_plot_redraws_a_reproduce_folders_figures_and_report_from_its_"
      "files"]),
    ("executor: a job not ready started anyway", EXECUTOR,
     "i = next((i for i in waiting if ready is None or ready(i)), None)",
     "i = next((i for i in waiting), None)", T_WAITS),
    ("executor: the pool not refilled after the caller files a result", EXECUTOR,
     "                fill()  # what the caller filed may have made a waiting job ready\n",
     "", T_WAITS),
    ("pointer: a mission's states kept after the encoder's weights are written", POINTER,
     "versions = tuple(p._version for p in parameters) if fixed else None",
     "versions = () if fixed else None", T_KEPT),
    ("pointer: a mission's states kept under dropout", POINTER,
     "fixed = not grad and not encoder.training", "fixed = not grad", T_KEPT),
    ("corpus: the docstrings of a handler's or a case's statements left out", PRETRAIN,
     "HOLDS_STATEMENTS = (ast.stmt, ast.excepthandler, ast.match_case)",
     "HOLDS_STATEMENTS = (ast.stmt,)", T_DOCSTRINGS),
    ("dqn: advantage learning raises a suboptimal action's target", DQN,
     "target = target - config.action_gap * (best - q_now",
     "target = target + config.action_gap * (best - q_now",
     ["tests/test_dqn.py::test_advantage_learning_lowers_each_target_by_alpha_times_the_"
      "actions_advantage"]),
    ("no-op mask: pickup facing an empty cell taken for a move", ENV,
     "noops[:, PICKUP] = ~IS_OBJECT_CODE[ahead]", "noops[:, PICKUP] = False",
     ["tests/test_env.py::test_the_no_op_mask_agrees_with_minigrid"]),
    ("no-op mask: forward into an object taken for a move", ENV,
     'noops[:, FORWARD] = ahead != OBJECT_TO_IDX["empty"]',
     'noops[:, FORWARD] = ahead == OBJECT_TO_IDX["wall"]',
     ["tests/test_env.py::test_the_no_op_mask_agrees_with_minigrid"]),
    ("no-op mask: the agent's row read as its column", ENV,
     "x, y = flat // h, flat % h", "y, x = flat // h, flat % h",
     ["tests/test_env.py::test_the_no_op_mask_agrees_with_minigrid"]),
    ("composed policy: no-ops not masked", VALUES,
     "        return greedy_actions(q, goals_present, self.noops(obs)).cpu().numpy()",
     "        return greedy_actions(q, goals_present).cpu().numpy()",
     ["tests/test_exact.py::test_the_policy_acts_among_the_actions_that_change_the_room"]),
    ("composed policy: rows of joined policies masked when theirs is not", VALUES,
     "noop_actions(obs) & masked[:, None] if masked.any()",
     "noop_actions(obs) if masked.any()",
     ["tests/test_exact.py::test_the_policy_acts_among_the_actions_that_change_the_room"]),
    ("sequence policy: the lookahead's aim may be a no-op", STAGES,
     "aimed = (aimed_q if noops is None else np.where(noops, -np.inf, aimed_q)).argmax(1)",
     "aimed = aimed_q.argmax(1)",
     ["tests/test_sequences.py::test_the_sequence_policy_acts_among_the_actions_that_change_"
      "the_room"]),
    ("dqn: the no-op mask left out of the bootstrap", DQN,
     "    if not config.mask_noops:\n        return q\n",
     "    if config.mask_noops:\n        return q\n",
     ["tests/test_dqn.py::test_masking_no_ops_bootstraps_from_the_best_action_that_changes_"
      "the_room"]),
    ("dqn: random actions among every action under mask_noops", DQN,
     "actions = np.where(noops, -1.0, rng.random((n, NUM_ACTIONS))).argmax(1)",
     "actions = rng.integers(NUM_ACTIONS, size=n)",
     ["tests/test_dqn.py::test_masking_no_ops_explores_among_the_actions_that_change_the_"
      "room"]),
    ("replay: the views of obs and next_obs swapped", DQN,
     "wall.view(2, len(idx), *wall.shape[1:]).transpose(0, 1)",
     "wall.view(2, len(idx), *wall.shape[1:]).transpose(0, 1).flip(1)",
     ["tests/test_dqn.py::test_the_replay_keeps_each_rooms_views_and_no_ops_and_derives_them_"
      "again_on_load"]),
    ("replay: the kept no-ops of obs, not next_obs", DQN,
     "self.next_noops[idx] = noop_actions(self.next_obs[idx])",
     "self.next_noops[idx] = noop_actions(self.obs[idx])",
     ["tests/test_dqn.py::test_the_replay_keeps_each_rooms_views_and_no_ops_and_derives_them_"
      "again_on_load"]),
    ("replay: a loaded replay's views left undrawn", DQN,
     "        for start in range(0, n, 4096):", "        for start in range(0, 0, 4096):",
     ["tests/test_dqn.py::test_the_replay_keeps_each_rooms_views_and_no_ops_and_derives_them_"
      "again_on_load"]),
    ("corpus: docstrings in depth-first order", PRETRAIN,
     "node = queue.popleft()", "node = queue.pop()", T_DOCSTRINGS),
    ("phrase: the words trained on never kept", READING,
     "self.trained_words.update(self.subword_ids(mission))", "pass", T_PHRASE),
    ("phrase: the words trained on taken for the untrained", READING,
     "if i not in self.trained_words]", "if i in self.trained_words]", T_PHRASE),
    ("finetune: a mission read right at once not noted", FINETUNE,
     "    translator.note_trained(mission)  # read right", "    # read right", T_NOTED),
    ("a learning step: tied embeddings' lookups left dense", DECODING,
     "            embeddings.sparse = True\n", "            embeddings.sparse = False\n",
     T_STEP),
    ("a learning step: bf16 asked, fp32 run", DECODING,
     'enabled=precision == "bf16"', 'enabled=precision == "fp16"', T_STEP),
    ("a bf16 step: the env reward's rollouts under its autocast", FINETUNE,
     "    with torch.autocast(translator.device.type, enabled=False):",
     "    with torch.autocast(translator.device.type, enabled=True):",
     ["tests/test_finetune.py::test_a_bf16_step_with_env_feedback_rolls_out_learned_values_at_"
      "their_own_precision"]),
    ("pretraining: bf16 asked, fp32 run", "goalgebra/translators/pretrain.py",
     'enabled=config.precision == "bf16"', "enabled=False",
     ["tests/test_pretrain.py::test_bf16_pretraining_runs_its_matrix_products_in_bfloat16"]),
    ("the command: glibc's mmap threshold left as it was", "goalgebra/cli.py",
     "(-3, KEPT_BLOCK_BYTES)", "(-4, KEPT_BLOCK_BYTES)", ["tests/test_cli.py"]),
    ("a saved setting from before precision read at today's default", "goalgebra/options.py",
     "    data = {**{k: v for k, v in ADDED_SETTINGS.items() if k in names}, **data}\n", "",
     ["tests/test_options.py"]),
    ("the default precision: AMX not taken for native bf16", DECODING,
     "cpu._is_avx512_bf16_supported() or cpu._is_amx_tile_supported()",
     "cpu._is_avx512_bf16_supported()", ["tests/test_finetune.py"]),
    ("the pretraining model's random parts: the seed ignored", "goalgebra/translators/models.py",
     "            torch.manual_seed(seed)\n", "            pass\n",
     ["tests/test_seq2seq.py::test_the_pretraining_model_starts_from_the_same_weights_for_the_"
      "same_seed"]),
    ("pretrained weights known by their file's checksum", "goalgebra/experiments/serial.py",
     '    return (storage.tensors_sha256(storage.verified(version, "model.safetensors")),',
     '    return (version[1]["files"]["model.safetensors"],', T_WEIGHTS),
    ("a folder that recorded the weights' file checksum refused", "goalgebra/experiments/serial.py",
     "theirs not in (identities or (None,))", "theirs != identity",
     T_WEIGHTS),
    ("phrase: colours alone take the next phrase's noun when no break opened them", READING,
     "if opened[k] and colours_alone", "if colours_alone",
     ["tests/test_phrase.py::test_roles_read_as_a_union_of_phrases"]),
    ("phrase: no noun left out (\"a grey or a red key\" as grey or red keys)", READING,
     "            phrases[k] = (phrases[k][0], list(phrases[k + 1][1]), [], [], [])\n",
     "            pass\n", ["tests/test_phrase.py::test_roles_read_as_a_union_of_phrases"]),
    ("phrase: a noun phrase after not excluded kind by kind (\"but a red key\")", READING,
     "if noun and excluded_colours and kinds_at is None:", "if False:",
     ["tests/test_phrase.py::test_roles_read_as_a_union_of_phrases"]),
    ("finetune: Adam's epsilon left at torch's", FINETUNE,
     "lr=config.lr, eps=config.adam_eps, fused=True)", "lr=config.lr, fused=True)",
     ["tests/test_finetune.py::test_a_word_every_sample_reads_alike_keeps_its_role_under_the_"
      "extended_preset"]),
    ("serial: the paraphrases left out of a series", "goalgebra/experiments/serial.py",
     "        series += list(PARAPHRASE_TRAINING[:config.paraphrase_tasks])\n", "",
     ["tests/test_serial.py::test_a_series_of_the_whole_language_learns_the_paraphrases_after_"
      "the_extended_tasks"]),
    ("serial: the readings kept out of the missions' order", "goalgebra/experiments/serial.py",
     'record["readings"].append(texts)', 'record["readings"].append(texts[::-1])',
     ["tests/test_serial.py::test_one_task_learned_with_the_best_preset_reads_every_mission"]),
    ("wrong readings: the last task's truth for its reading", "benchmarks/wrong_readings.py",
     'last = texts[CONJUNCTIONS.index(record["order"][after - 1])] if after else None',
     'last = record["order"][after - 1] if after else None',
     ["tests/test_benchmarks.py::test_wrong_readings_sorts_each_untrained_mission_by_what_it_"
      "got_right"]),
    ("seq2seq: missions read together all attend to the first", "goalgebra/translators/seq2seq.py",
     "hidden, mask = context.hidden[mission_of_row], context.mask[mission_of_row]",
     "hidden, mask = context.hidden[:1].expand(n_rows, -1, -1), "
     "context.mask[:1].expand(n_rows, -1)", T_TOGETHER),
    ("seq2seq: rows of missions read together shared", "goalgebra/translators/seq2seq.py",
     "ids = (owners[i],) + ids", "ids = (0,) + ids", T_TOGETHER),
    ("seq2seq: missions read together go on past their end", "goalgebra/translators/seq2seq.py",
     "live = [i for i in live if seqs[i][-1] != self.end]", "live = live", T_TOGETHER),
    ("phrase: an 'and' between two noun phrases acted on as 'or'", READING,
     "        both = self.joins_two_objects(mission, roles)\n", "        both = None\n",
     [T_AND]),
    ("phrase: 'and' taken as joining two objects when one phrase holds both", READING,
     "both not in (first, second)", "True", [T_AND]),
    ("phrase: the context head left out of the role scores", PHRASE,
     "            scores = scores + self.context_gain * self.context_head(self.states(ids))\n",
     "            pass\n", [T_CONTEXT]),
    ("phrase: contextual states read at their own length", PHRASE,
     "states = nn.functional.normalize(hidden[0, 1:-1], dim=-1)", "states = hidden[0, 1:-1]",
     [T_CONTEXT]),
    ("phrase: contextual states read without [CLS] and [SEP]", PHRASE,
     "torch.cat([cls, ids, sep])[None]).last_hidden_state", "ids[None]).last_hidden_state",
     [T_CONTEXT]),
    ("phrase: contextual states kept across new weights", PHRASE,
     "        self.kept_states.clear()  # they were read with other weights\n", "", [T_CONTEXT]),
    ("reading BERT: no token-type embedding", READING,
     '+ self.w[f"{e}.token_type_embeddings.weight"][0], f"{e}.LayerNorm")', ', f"{e}.LayerNorm")',
     [T_CONTEXT]),
    ("reading BERT: attention without its residual", READING,
     'self.dense(mixed, f"{at}.attention.output.dense") + x,',
     'self.dense(mixed, f"{at}.attention.output.dense"),', [T_CONTEXT]),
    ("reading BERT: GELU left out", READING,
     "            inner = (0.5 * inner * (1 + _erf(", "            inner = (inner + 0 * (1 + _erf(",
     [T_CONTEXT]),
    ("reader: a word read as a primitive its embedding is far from", READING,
     "        primitives[match[:, :len(PRIMITIVES)] < self.threshold[:len(PRIMITIVES)]] = "
     "-np.inf\n", "", T_READER),
    ("reader: roles drawn by cumulative sums over the words, not the roles", READING,
     "cdf = np.cumsum(self.role_probs(mission), -1)",
     "cdf = np.cumsum(self.role_probs(mission), 0)", T_READER),
    ("reader: the lexicon at its raw scale", READING,
     "            + LEXICON_GAIN * self.lexicon[ids]", "            + self.lexicon[ids]", T_READER),
    ("a refused folder's differing setting named without its old value",
     "goalgebra/experiments/records.py",
     "theirs, ours = saved.get(key, old), config.get(key, old)",
     "theirs, ours = saved.get(key), config.get(key)", ["tests/test_records.py"]),
]


def run_mutant(name: str, path: str, old: str, new: str, tests: list[str], timeout: int) -> dict:
    with open(path) as f:
        source = f.read()
    if source.count(old) != 1:
        raise SystemExit(f"mutant {name!r}: its original occurs {source.count(old)} times in "
                         f"{path}, not once")
    start = time.time()
    try:
        with open(path, "w") as f:
            f.write(source.replace(old, new))
        env = {**os.environ, "PYTHONPATH": os.getcwd()}
        try:
            result = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p",
                                     "no:cacheprovider", *tests], capture_output=True,
                                    text=True, timeout=timeout, env=env)
            status = "survived" if result.returncode == 0 else "killed"
            failed = next((line for line in result.stdout.splitlines()
                           if line.startswith("FAILED")), "")
        except subprocess.TimeoutExpired:
            status, failed = "timeout", ""
    finally:
        with open(path, "w") as f:
            f.write(source)
    return {"name": name, "file": path, "status": status, "by": failed[:160],
            "seconds": round(time.time() - start, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="run the mutants whose name starts so")
    ap.add_argument("--timeout", type=int, default=900, help="seconds per mutant")
    ap.add_argument("--out", default="mutants.json", help="results, one object per mutant")
    ap.add_argument("--check", action="store_true",
                    help="only check that every mutant's original occurs once in its file")
    args = ap.parse_args()
    if args.check:
        stale = [f"{name}: {path}" for name, path, old, _, _ in MUTANTS
                 if not os.path.exists(path) or Path(path).read_text().count(old) != 1]
        print("\n".join(stale) or f"all {len(MUTANTS)} mutants apply")
        raise SystemExit(1 if stale else 0)
    results = []
    for name, path, old, new, tests in MUTANTS:
        if name.startswith(args.only):
            results.append(run_mutant(name, path, old, new, tests, args.timeout))
            r = results[-1]
            print(f"{r['status']:8s} {r['seconds']:6.1f}s  {name}  {r['by']}", flush=True)
            with open(args.out + ".tmp", "w") as f:
                json.dump(results, f, indent=1)
            os.replace(args.out + ".tmp", args.out)
    killed = sum(r["status"] == "killed" for r in results)
    timeouts = sum(r["status"] == "timeout" for r in results)
    print(f"{killed}/{len(results)} killed, {timeouts} timed out")


if __name__ == "__main__":
    main()
