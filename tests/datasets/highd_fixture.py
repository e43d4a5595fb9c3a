"""Writes tiny highD-format recordings of analytic lane swaps (known ground truth) for the loader tests.

Each car drives at a constant forward speed and changes lanes along a minimum-jerk lateral
profile, so every state the loader returns can be compared with a closed form. Positions are
given in the driving frame (x forward, y left, py = 0 on the ego's starting lane, -4 on the
lane to its right) and written in highD's image coordinates for driving direction 1 or 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

LENGTH, WIDTH = 5.0, 2.0
NEIGHBOURS = ["precedingId", "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
              "rightPrecedingId", "rightAlongsideId", "rightFollowingId"]


def minjerk(t, start, duration, y_from, y_to):
    """(y, dy/dt) of a minimum-jerk move from y_from to y_to during [start, start + duration]."""
    tau = np.clip((np.asarray(t, float) - start) / duration, 0.0, 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = np.where((tau > 0) & (tau < 1), (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration, 0.0)
    return y_from + (y_to - y_from) * s, (y_to - y_from) * ds


def swap(v_ego=28.0, v_other=27.0, gap=8.0, t_ego=3.0, t_other=4.6, d_ego=3.0, d_other=2.6):
    """Closed-form ego (0 -> -4) and other (-4 -> 0) motion: a function t -> [2, T, 4] in the driving frame."""

    def states(t):
        t = np.asarray(t, float)
        ye, vye = minjerk(t, t_ego, d_ego, 0.0, -4.0)
        yo, vyo = minjerk(t, t_other, d_other, -4.0, 0.0)
        ego = np.stack([10.0 + v_ego * t, ye, np.full_like(t, v_ego), vye], -1)
        oth = np.stack([10.0 + gap + v_other * t, yo, np.full_like(t, v_other), vyo], -1)
        return np.stack([ego, oth])

    return states


def write_recording(folder, rec: int, motion, seconds: float = 10.0, fps: float = 25.0, direction: int = 2,
                    velocity_scale: float = 1.0, drop_column: str | None = None, lane_ids=True) -> Path:
    """Write ``NN_tracks.csv``, ``NN_tracksMeta.csv``, ``NN_recordingMeta.csv`` for two cars (ids 1, 2)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    frames = np.arange(int(round(seconds * fps)))
    S = motion(frames / fps)  # [2, T, 4] driving frame
    if direction == 2:  # lower lanes, +x; image y down, so left = -y; ego lane centre at y = 22
        markings = np.array([20.0, 24.0, 28.0])
        xc, yc = 100.0 + S[..., 0], 22.0 - S[..., 1]
        xv, yv = S[..., 2], -S[..., 3]
    else:  # upper lanes, -x; left = +y; ego lane centre at y = 14
        markings = np.array([8.0, 12.0, 16.0])
        xc, yc = 400.0 - S[..., 0], 14.0 + S[..., 1]
        xv, yv = -S[..., 2], S[..., 3]
    base_lane = 2 if direction == 1 else 4
    lane = base_lane + np.searchsorted(markings, yc) - 1
    rows = []
    for i in range(2):
        o = 1 - i
        for k, f in enumerate(frames):
            nb = dict.fromkeys(NEIGHBOURS, 0)
            ahead = S[o, k, 0] > S[i, k, 0]
            if lane[o, k] == lane[i, k]:
                nb["precedingId" if ahead else "followingId"] = o + 1
            else:
                side = "left" if S[o, k, 1] > S[i, k, 1] else "right"
                along = abs(S[o, k, 0] - S[i, k, 0]) < LENGTH
                where = "Alongside" if along else ("Preceding" if ahead else "Following")
                nb[f"{side}{where}Id"] = o + 1
            rows.append({"frame": int(f) + 1, "id": i + 1, "x": xc[i, k] - LENGTH / 2, "y": yc[i, k] - WIDTH / 2,
                         "width": LENGTH, "height": WIDTH, "xVelocity": xv[i, k] * velocity_scale,
                         "yVelocity": yv[i, k] * velocity_scale, "xAcceleration": 0.0, "yAcceleration": 0.0,
                         "laneId": int(lane[i, k]) if lane_ids else base_lane, **nb})
    tracks = pd.DataFrame(rows)
    if drop_column is not None:
        tracks = tracks.drop(columns=drop_column)
    p = folder / f"{rec:02d}_"
    tracks.to_csv(f"{p}tracks.csv", index=False)
    meta = [{"id": i + 1, "width": LENGTH, "height": WIDTH, "initialFrame": 1, "finalFrame": len(frames),
             "numFrames": len(frames), "class": "Car", "drivingDirection": direction,
             "numLaneChanges": int(np.sum(np.diff(lane[i]) != 0)) if lane_ids else 0,
             "minXVelocity": float(np.abs(xv[i]).min()), "maxXVelocity": float(np.abs(xv[i]).max()),
             "meanXVelocity": float(np.abs(xv[i]).mean())} for i in range(2)]
    pd.DataFrame(meta).to_csv(f"{p}tracksMeta.csv", index=False)
    pd.DataFrame([{"id": rec, "frameRate": fps, "locationId": 1, "speedLimit": -1, "numVehicles": 2,
                   "upperLaneMarkings": "8.0;12.0;16.0", "lowerLaneMarkings": "20.0;24.0;28.0"}]).to_csv(
        f"{p}recordingMeta.csv", index=False)
    return folder
