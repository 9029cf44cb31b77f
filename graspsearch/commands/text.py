"""Plans as text, the same table for every command that prints one (``grasp``, ``plan-files``, ``plan``,
``demo``).

Every printed length is in metres, as in the JSON outputs, the wire, saved plans and camera files: one
unit for everything a user copies into a robot program.  Four decimals are 0.1 mm.  Directions (the
approach, tool z) are unit vectors in the world frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["format_reply"]


def format_reply(reply: Any) -> str:
    """A plan reply (``client.protocol.PlanReply``) as text.

    A header (the scene and the service instance when a service answered), then one line per grasp:
    rank, quality, the opening ``width_m``, whether the contacts are flat or curved (``flat_contacts``;
    ``?`` from a service older than protocol 1.3), the two contacts and the approach direction; or, when
    there is no grasp, the reason and the refused optima by reason; then the library's time per stage.
    """
    head = f"object {reply.target}, {len(reply.grasps)} grasps"
    if reply.instance:
        head = (
            f"scene {reply.scene!r} revision {reply.revision}, {head}"
            f" ({'cached' if reply.cached else 'computed'} by {reply.instance} in {reply.service_ms:.0f} ms)"
        )
    lines = [head]
    if reply.status != "ok":
        lines.append(f"not graspable: {reply.reason}" if reply.status == "not_graspable" else reply.reason)
        refused = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in reply.rejected.items() if v)
        if refused:
            lines.append(f"  refused optima: {refused}")
    if reply.grasps:
        c1, c2 = "contact 1 (m)", "contact 2 (m)"
        lines.append(f"{'#':>2} {'quality':>7} {'width_m':>7} {'contacts':>8}  {c1:<28}{c2:<28}approach")
    for i, g in enumerate(reply.grasps):
        c1, c2 = (", ".join(f"{x:+.4f}" for x in c) for c in np.asarray(g.contacts))
        a = ", ".join(f"{x:+.2f}" for x in np.asarray(g.pose)[:3, 2])
        kind = {True: "flat", False: "curved"}.get(g.flat_contacts, "?")
        lines.append(f"{i:>2} {g.quality:7.3f} {g.width:7.4f} {kind:>8}  ({c1}) ({c2}) ({a})")
    if any(g.flat_contacts is False for g in reply.grasps):
        lines.append("curved contacts hold less often than flat ones: check such a pick")
    t = reply.timings_ms
    if t:
        lines.append("library ms: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()))
    return "\n".join(lines)
