"""The 1 kHz loop from Python: `with vs.Realtime(model) as rt: ...`."""
from __future__ import annotations

from . import _core


class Realtime(_core.CoreRealtime):
    """Steps `model` on a Rust thread at `rate_hz` (default 1 kHz).

    Realtime(model, rate_hz=1000.0, radius=0.02, weights="runtime",
             coupling_stiffness=200.0, coupling_damping=0.5, tip_radius=0.008,
             solver="direct-single", locality=1.0, tool="sphere", force_limit=8.0,
             force_rate_limit=1000.0, haptic_rate_hz=4000.0)

    The default tool is a rigid sphere of radius `tip_radius` (a fingertip,
    8 mm) whose centre is the device point, in implicit contact with the
    surface (docs/model.md §14): the force is the tissue's. tool="patch" is
    the older spring-coupled patch probe (§9).

    Multirate (docs/model.md §16): the body is stepped at the rate its
    step allows (rate_hz is asked for, stats()["rate_hz"] is what it gets),
    while a haptic thread at haptic_rate_hz computes the device force from
    the contact's local stiffness that each step publishes; feedback_force()
    is that force, model_force() the step's own. haptic_rate_hz=None runs
    single-rate (the device force is the step's).

    pause() holds the body where it is (stats()["paused"]), step_once()
    advances it by one step while paused, resume() lets it run.

    rate_hz must lie in [1, 20000] Hz. set_device(position) moves the tool
    (m); release() lifts it; positions(), feedback_force() (N),
    contact_point(), stats() read the newest step without blocking; stop()
    ends the loop (at once, not after the period) and returns the final
    (positions, velocities).

    Safety (docs/model.md §10.1-10.2): the feedback force never exceeds
    `force_limit` (N) nor changes faster than `force_rate_limit` (N/s). A
    diverged or exploded state halts the loop: stats()["status"] is "fault",
    stats()["error"] says why, the force is zero and `running` is False
    until reset(), which brings it back to rest and resumes.
    """

    def __new__(cls, model, *args, **kwargs):
        self = super().__new__(cls, model, *args, **kwargs)
        self.model = model
        self.final_state = None
        # Like Model and Simulation, one row per surface vertex: the solid
        # model's interior nodes stay inside the engine (docs/api.md).
        self._ns = getattr(model, "n_surface", None)
        return self

    def __init__(self, *args, **kwargs):
        pass

    def positions(self):
        """Newest positions, (n,3) float32, one row per surface vertex, m."""
        return super().positions()[: self._ns]

    def frame(self):
        f = super().frame()
        f["positions"] = f["positions"][: self._ns]
        return f

    def stop(self):
        out = super().stop()
        if out is not None:
            self.final_state = (out[0][: self._ns], out[1][: self._ns])
        return self.final_state

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
        return False
