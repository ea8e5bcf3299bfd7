"""The ground every stage stands on: the Boolean algebra of tasks and its missions
(``algebra``), BabyAI's PickUpObj room (``env``) and rooms stepped together (``rollout``)."""
