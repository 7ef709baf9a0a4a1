"""The other ROS 2 participant of tests/ros2_bridge.rs: CycloneDDS (its Python binding, an
independent DDS implementation) with the ROS 2 message types declared by their DDS names.

It publishes a pose (geometry_msgs/PoseStamped, or nav_msgs/Odometry) and a perception raster (sensor_msgs/Image,
mono8, the local layout) stamped alike, then keeps publishing the same pose with newer stamps
until the three nav_msgs/OccupancyGrid it receives for one stamp hold a set cell (the upload
reached the map) or the time is up, and writes the last complete set, with the map version
(std_msgs/UInt64), as JSON.

Usage: participant.py DOMAIN RASTER_FILE OUT_JSON X_M Y_M YAW_RAD TIMEOUT_S [pose|odometry]
"""

import json
import math
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int8, int32, sequence, uint8, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class MapMetaData(IdlStruct, typename="nav_msgs::msg::dds_::MapMetaData_"):
    map_load_time: Time
    resolution: float32
    width: uint32
    height: uint32
    origin: Pose


@dataclass
class OccupancyGrid(IdlStruct, typename="nav_msgs::msg::dds_::OccupancyGrid_"):
    header: Header
    info: MapMetaData
    data: sequence[int8]


@dataclass
class UInt64(IdlStruct, typename="std_msgs::msg::dds_::UInt64_"):
    data: uint64


CLASSES = ["divider", "ped_crossing", "boundary"]


def stamp(ns):
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def main():
    domain, raster_file, out_path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    x, y, yaw, timeout_s = (float(v) for v in sys.argv[4:8])
    odometry = len(sys.argv) > 8 and sys.argv[8] == "odometry"
    raster = open(raster_file, "rb").read()
    assert len(raster) == 60_000, len(raster)

    dp = DomainParticipant(domain)
    # Plain CDR (XCDR1), as ROS 2's own middlewares write it.
    xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
    send = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(5), xcdr1)
    take = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1),
        xcdr1,
    )
    pose_w = DataWriter(dp, Topic(dp, "rt/hrmap/pose", Odometry if odometry else PoseStamped), qos=send)
    image_w = DataWriter(dp, Topic(dp, "rt/hrmap/perception", Image), qos=send)
    grid_r = {
        c: DataReader(dp, Topic(dp, f"rt/hrmap/prior/{c}", OccupancyGrid), qos=take) for c in CLASSES
    }
    version_r = DataReader(dp, Topic(dp, "rt/hrmap/map_version", UInt64), qos=take)

    orientation = Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
    def pose_at(ns):
        header = Header(stamp=stamp(ns), frame_id="map")
        pose = Pose(position=Point(x=x, y=y, z=0.0), orientation=orientation)
        if not odometry:
            return PoseStamped(header=header, pose=pose)
        zero = Vector3(x=0.0, y=0.0, z=0.0)
        covariance = [0.01 * (i % 7 == 0) for i in range(36)]
        return Odometry(
            header=header,
            child_frame_id="base_link",
            pose=PoseWithCovariance(pose=pose, covariance=covariance),
            twist=TwistWithCovariance(twist=Twist(linear=Vector3(x=5.0, y=0.0, z=0.0), angular=zero), covariance=covariance),
        )

    t0 = 1_700_000_000_000_000_000
    image = Image(
        header=Header(stamp=stamp(t0), frame_id="base_link"),
        height=600,
        width=100,
        encoding="mono8",
        is_bigendian=0,
        step=100,
        data=list(raster),
    )
    deadline = time.monotonic() + timeout_s
    got, versions, sent_image, n = {}, [], False, 0
    last = None
    while time.monotonic() < deadline:
        # Discovery first: the bridge's subscriptions must match before a best-effort sample
        # can reach them.
        if pose_w.get_publication_matched_status().current_count == 0:
            time.sleep(0.1)
            continue
        ns = t0 + n * 100_000_000
        pose_w.write(pose_at(ns))
        if not sent_image and image_w.get_publication_matched_status().current_count > 0:
            time.sleep(0.2)
            image_w.write(image)
            sent_image = True
        n += 1
        time.sleep(0.2)
        for c, r in grid_r.items():
            for g in r.take(N=10):
                key = g.header.stamp.sec * 1_000_000_000 + g.header.stamp.nanosec
                got.setdefault(key, {})[c] = g
        for v in version_r.take(N=10):
            versions.append(v.data)
        full = [k for k, v in got.items() if len(v) == 3]
        if full:
            last = max(full)
            if sent_image and any(any(d != 0 for d in got[last][c].data) for c in CLASSES):
                break
    if last is None:
        print("no complete set of grids received", file=sys.stderr)
        sys.exit(1)
    out = {
        "stamp_ns": last,
        "sent_image": sent_image,
        "versions": versions,
        "grids": {
            c: {
                "frame_id": g.header.frame_id,
                "resolution": g.info.resolution,
                "width": g.info.width,
                "height": g.info.height,
                "origin": [
                    g.info.origin.position.x,
                    g.info.origin.position.y,
                    g.info.origin.orientation.z,
                    g.info.origin.orientation.w,
                ],
                "data": list(g.data),
            }
            for c, g in got[last].items()
        },
    }
    with open(out_path, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
