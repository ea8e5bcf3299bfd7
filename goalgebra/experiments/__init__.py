"""The paper's experiments: tasks in series (``serial``), the non-compositional baseline
(``baseline``), trial records (``records``), independent jobs (``executor``), the whole grid
(``reproduce``), tables and the report (``report``), figures (``plots``) and the paper's own
numbers (``paper``)."""
