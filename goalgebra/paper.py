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
