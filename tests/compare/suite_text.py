"""TOML text of the small suites the compare tests run: header, defaults, scenarios, two LQR rows."""

CONTROLLERS = """
[[controllers]]
id = "lqr"
kind = "lqr"
[[controllers]]
id = "lqr_20hz"
kind = "lqr"
trigger = { kind = "periodic", rate_hz = 20 }
"""

PAPER_START = """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
x0 = [1.1, 0.2, 0.0]
"""  # the paper's ellipse and initial state, as one scenario row


def suite_toml(name: str, scenarios: str, *, seed: int = 0, seeds: int = 1, horizon: float = 0.5, dt: float = 0.001,
               defaults: str = "lane_half_width = 0.2\n") -> str:
    """A suite with the paper's box, the given [scenario_defaults] extras and [[scenarios]] rows."""
    return (f'name = "{name}"\nseed = {seed}\nseeds = {seeds}\n[scenario_defaults]\nhorizon = {horizon}\ndt = {dt}\n'
            f"limits = {{ v_max = 6.04, w_max = 6.04 }}\n{defaults}{scenarios}{CONTROLLERS}")
