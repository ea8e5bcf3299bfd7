"""The ground every stage stands on: the Boolean algebra of tasks and its missions
(``algebra``), stages in time and their wording (``sequences``), BabyAI's PickUpObj room and its
sequential form (``env``, ids in ``registry``) and rooms stepped together (``rollout``)."""
