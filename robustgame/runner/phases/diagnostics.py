"""``diagnostics``: each trained scheme's own report on itself (design §2).

A scheme that plays a game checks whether its final point is an equilibrium
(:meth:`robustgame.schemes.SchemeBase.diagnose`); this phase only calls each scheme's hook and
keeps what comes back under ``state["diagnostics"][scheme]``. ``equilibrium.enabled: false``
skips it.
"""

from __future__ import annotations

from robustgame.runner.context import RunContext

__all__ = ["Diagnostics"]


class Diagnostics:
    """Calls every scheme's ``diagnose`` once its forecaster is trained and evaluated."""

    name = "diagnostics"

    def __init__(self, schemes: list) -> None:
        self.schemes = schemes

    def run(self, ctx: RunContext) -> None:
        with ctx.timed(self.name):
            if not ctx.cfg.equilibrium.enabled:
                ctx.state["diagnostics"] = {"skipped": True}
                return
            out = {}
            for scheme in self.schemes:
                report = scheme.diagnose(ctx)
                if report is not None:
                    out[scheme.name] = report
            ctx.state["diagnostics"] = out
