"""Numbers reported in the source paper (Cohen, Nangue Tasse et al., 2021), to print beside ours."""

# Appendix A: success of each learned primitive value function over 100 episodes, mean and
# standard deviation over 10 runs.
APPENDIX_A: dict[str, tuple[float, float]] = {
    "pickup_ball": (0.997, 0.004),
    "pickup_box": (0.996, 0.006),
    "pickup_key": (1.000, 0.000),
    "pickup_red": (0.996, 0.005),
    "pickup_blue": (0.999, 0.003),
    "pickup_green": (1.000, 0.000),
    "pickup_grey": (0.996, 0.005),
    "pickup_purple": (0.996, 0.005),
    "pickup_yellow": (0.995, 0.008),
}

# Section 5 (tasks learned in series, 10 trials): how many fewer training steps the second
# and the last task took than the first, with the pretrained and the randomly initialised T5.
TRANSFER: dict[str, tuple[float, float]] = {"pretrained": (0.86, 0.98), "random": (0.06, 0.80)}
