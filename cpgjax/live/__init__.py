"""Babbling and imitation on a real puppet (seed Section III): real servos, a real camera.

``camera``: the camera source (a device index, a stream URL or a video file) read on
its own thread, the palm marker detected in every frame; ``settle``: when the
picture has stopped swinging, from successive marker positions; ``servos``: the
servo side (the handshake, slew-limited moves, the rest ramp and the release of
``cpgjax.hardware``); ``record``: the append-only log of every (command, marker,
time) pair and what a resume reads back; ``trail``: Table I's step
(``babbling.propose`` / ``babbling.judge``) on one live trail, and the trail a log
replays to; ``preview``: the camera's frames with the trail drawn; ``run``: the
babbling and the reprojection on the rig, with every stop; ``cli``: ``cpgjax babble``.

Imitation on a real puppet: ``imitate``: ``cpgjax imitate --inverse DIR`` (the CPG from a
babbling folder's inverse model); ``recording``: the camera's frames and the stream's ticks while
the CPG plays, resampled onto the puppet's time; ``imitator``: that loop against the mentor's
(report.json, fig8.png, imitator.mp4); ``stream_record``: ``cpgjax stream --record``; ``demo``
and ``demo_cli``: ``cpgjax demo --rig``, the whole path on the rig.
"""
