"""The stream dictionary: names, clock domains, units, frames and ranges of every raw stream.

The recorder writes exactly these columns and ingest refuses anything else, so
units and frames are fixed in one place rather than implied by column names.
"""

from __future__ import annotations

import math

from schemas.authority import OWNERS
from schemas.common import RejectionCode
from schemas.raw import ColumnSpec, StreamSpec

CAMERAS = ("wrist", "scene")
# Device modes select the mapper scale; "idle" is the device with the clutch released.
DEVICE_MODES = ("coarse", "fine", "idle")

# Generous physical bounds: a value outside them is a unit or frame defect, not motion.
JOINT_RANGE = (-2 * math.pi, 2 * math.pi)


def expected_streams(joint_names: list[str], rates: dict[str, float]) -> list[StreamSpec]:
    n = len(joint_names)
    joints = dict(width=n, names=list(joint_names))
    rejection_codes = [code.value for code in RejectionCode]
    specs = [
        StreamSpec(
            name="teleop.raw", file="teleop.raw.parquet", clock_domain="device",
            nominal_rate_hz=rates["device"],
            columns={
                "axes": ColumnSpec(dtype="float64", width=6, unit="mm|deg", frame="device",
                                   range=(-1e3, 1e3), names=["x", "y", "z", "rx", "ry", "rz"]),
                "buttons": ColumnSpec(dtype="int64", width=1, unit="bitmask", range=(0, 255)),
                "clutch": ColumnSpec(dtype="bool", width=1, unit="engaged"),
                "mode": ColumnSpec(dtype="string", width=1, unit="enum", enum=list(DEVICE_MODES)),
                "tracking_confidence": ColumnSpec(dtype="float64", width=1, unit="1", range=(0.0, 1.0)),
            },
        ),
        StreamSpec(
            name="action.mapped", file="action.mapped.parquet", clock_domain="host",
            nominal_rate_hz=rates["control"],
            columns={
                "raw_seq": ColumnSpec(dtype="int64", width=1, unit="seq"),
                "tcp_pos": ColumnSpec(dtype="float64", width=3, unit="m", frame="base", range=(-2.0, 2.0),
                                      names=["x", "y", "z"]),
                "tcp_quat": ColumnSpec(dtype="float64", width=4, unit="quat_wxyz", frame="base", range=(-1.0, 1.0),
                                       names=["w", "x", "y", "z"]),
                "joint_target": ColumnSpec(dtype="float64", unit="rad", frame="joint", range=JOINT_RANGE, **joints),
                "gripper_target": ColumnSpec(dtype="float64", width=1, unit="closed_fraction", range=(0.0, 1.0)),
            },
        ),
        StreamSpec(
            name="action.sent", file="action.sent.parquet", clock_domain="host",
            nominal_rate_hz=rates["control"],
            columns={
                "mapped_seq": ColumnSpec(dtype="int64", width=1, unit="seq"),
                "joint_target": ColumnSpec(dtype="float64", unit="rad", frame="joint", range=JOINT_RANGE, **joints),
                "gripper_target": ColumnSpec(dtype="float64", width=1, unit="closed_fraction", range=(0.0, 1.0)),
                "projection_delta": ColumnSpec(dtype="float64", unit="rad", frame="joint", range=JOINT_RANGE,
                                               **joints),
                "rejection_code": ColumnSpec(dtype="string", width=1, unit="enum", enum=rejection_codes),
                "controller_mode": ColumnSpec(dtype="string", width=1, unit="enum", enum=["joint_position"]),
                "deadline": ColumnSpec(dtype="float64", width=1, unit="s", frame="host"),
                "t_ack": ColumnSpec(dtype="float64", width=1, unit="s", frame="controller",
                                    nan_means="never acknowledged by the controller"),
                "owner": ColumnSpec(dtype="string", width=1, unit="enum", enum=list(OWNERS)),
            },
        ),
        StreamSpec(
            name="joint_state", file="joint_state.parquet", clock_domain="controller",
            nominal_rate_hz=rates["joint_state"],
            columns={
                "position": ColumnSpec(dtype="float64", unit="rad", frame="joint", range=JOINT_RANGE, **joints),
                "velocity": ColumnSpec(dtype="float64", unit="rad/s", frame="joint", range=(-20.0, 20.0), **joints),
                "effort": ColumnSpec(dtype="float64", unit="N*m", frame="joint", range=(-500.0, 500.0), **joints),
            },
        ),
        StreamSpec(
            name="gripper_state", file="gripper_state.parquet", clock_domain="gripper",
            nominal_rate_hz=rates["gripper"],
            columns={"width": ColumnSpec(dtype="float64", width=1, unit="m", range=(0.0, 0.2))},
        ),
        StreamSpec(
            name="force", file="force.parquet", clock_domain="ft_sensor",
            nominal_rate_hz=rates["force"],
            columns={"wrench": ColumnSpec(dtype="float64", width=6, unit="N|N*m", frame="tcp", range=(-1e3, 1e3),
                                          names=["fx", "fy", "fz", "tx", "ty", "tz"])},
        ),
    ]
    for camera in CAMERAS:
        specs.append(
            StreamSpec(
                name=f"camera.{camera}", file=f"camera.{camera}.parquet", clock_domain=f"camera_{camera}",
                nominal_rate_hz=rates["camera"],
                columns={
                    "frame_index": ColumnSpec(dtype="int64", width=1, unit="index"),
                    "exposure_s": ColumnSpec(dtype="float64", width=1, unit="s", range=(0.0, 0.1)),
                },
            )
        )
    return specs
