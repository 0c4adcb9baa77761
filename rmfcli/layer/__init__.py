"""The deployment layer behind a pilot: the LiDAR safety filter, the detour out of a stall, and
their settings — one home that training and flight both use.

* ``filter`` — the nearest commanded acceleration that can still stop (``SafetyFilter``).
* ``detour`` — a reference steered round what holds the RMF still (``Detour``).
* ``settings`` — both resolved and pinned (``LayerSettings``), and the pilot's rate and box
  the layer runs at (``PilotLimits``).
* ``pilot`` — the layer applied to a controller (flight) or an environment (training).
"""
