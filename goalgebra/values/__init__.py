"""Value functions: the interface, composition and the composed policy (``compose``), exact
values from the layout (``exact``), acting on stages in time and the exact planner
(``stages``), Q-networks (``qnets``), deep Q-learning of the 11 value functions (``dqn``) and
its run folder (``dqn_run``)."""
