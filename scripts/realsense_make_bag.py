#!/usr/bin/env python3
"""Writes a small RealSense `.bag` recording whose every value is known, for dpoom's tests.

It uses pyrealsense2's `software_device` (a device made of frames we inject) and `recorder`
(librealsense's own bag writer), so the file is exactly what the RealSense viewer would write for
such a device, and librealsense's playback device reads it back.

Contents (the tests in tests/suite/realsense_bag.rs check them; keep the two in step):
- "Stereo Module": depth Z16, WIDTH x HEIGHT at FPS, DEPTH_FRAMES frames, depth units 0.001 m,
  intrinsics FX FY CX CY; pixel (u, v) of frame n holds 1000 + u + 2 v + n units, except column 0,
  which is 0 (invalid). Timestamps T0_MS + n * 1000 / FPS ms (global time).
- "Motion Module": gyro at GYRO_HZ reading (0, -0.5, 0) rad/s and accel at ACCEL_HZ reading
  (0, -9.81, 0) m/s^2 in the camera's IMU axes (x right, y down, z forward): a camera standing
  level and turning left at 0.5 rad/s. Same time base.

Writing takes as long as the recording (1 s): frames are injected at their real pace.

Usage: realsense_make_bag.py OUT.bag   (needs pyrealsense2 2.56; scripts/realsense-sdk.sh --bag OUT
does the set-up and then runs this).
"""

import sys
import time

import pyrealsense2 as rs

WIDTH, HEIGHT, FPS = 64, 48, 30
DEPTH_FRAMES = 30
FX, FY, CX, CY = 40.0, 41.0, 31.5, 23.5
DEPTH_UNITS_M = 0.001
GYRO_HZ, ACCEL_HZ = 200, 100
GYRO = (0.0, -0.5, 0.0)
ACCEL = (0.0, -9.81, 0.0)
T0_MS = 1_000_000.0


def depth_pixels(n: int) -> bytes:
    out = bytearray(WIDTH * HEIGHT * 2)
    for v in range(HEIGHT):
        for u in range(1, WIDTH):
            i = 2 * (v * WIDTH + u)
            out[i : i + 2] = (1000 + u + 2 * v + n).to_bytes(2, "little")
    return bytes(out)


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    path = sys.argv[1]

    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "dpoom test recording")
    dev.register_info(rs.camera_info.serial_number, "000000000000")
    depth_sensor = dev.add_sensor("Stereo Module")
    motion_sensor = dev.add_sensor("Motion Module")

    intr = rs.intrinsics()
    intr.width, intr.height = WIDTH, HEIGHT
    intr.fx, intr.fy, intr.ppx, intr.ppy = FX, FY, CX, CY
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid = rs.stream.depth, 0, 0
    vs.width, vs.height, vs.fps, vs.bpp = WIDTH, HEIGHT, FPS, 2
    vs.fmt = rs.format.z16
    vs.intrinsics = intr
    depth_profile = depth_sensor.add_video_stream(vs, True)
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)

    def motion(kind, uid, hz):
        ms = rs.motion_stream()
        ms.type, ms.index, ms.uid, ms.fps = kind, 0, uid, hz
        ms.fmt = rs.format.motion_xyz32f
        return motion_sensor.add_motion_stream(ms, True)

    gyro_profile = motion(rs.stream.gyro, 1, GYRO_HZ)
    accel_profile = motion(rs.stream.accel, 2, ACCEL_HZ)

    recorder = rs.recorder(path, dev)
    depth_sensor.open(depth_profile)
    motion_sensor.open([gyro_profile, accel_profile])
    depth_sensor.start(lambda f: None)
    motion_sensor.start(lambda f: None)

    duration_ms = DEPTH_FRAMES * 1000.0 / FPS
    events = []
    for n in range(DEPTH_FRAMES):
        events.append((n * 1000.0 / FPS, "depth", n))
    for n in range(int(duration_ms * GYRO_HZ / 1000.0)):
        events.append((n * 1000.0 / GYRO_HZ, "gyro", n))
    for n in range(int(duration_ms * ACCEL_HZ / 1000.0)):
        events.append((n * 1000.0 / ACCEL_HZ, "accel", n))
    events.sort(key=lambda e: (e[0], e[1]))

    # The recorder stamps each message with the host time it was written, and playback paces
    # itself by those stamps: inject in real time, or a 1 s recording plays back in 0.1 s.
    start = time.monotonic()
    for t_ms, kind, n in events:
        delay = start + t_ms / 1000.0 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if kind == "depth":
            f = rs.software_video_frame()
            f.pixels = depth_pixels(n)
            f.stride, f.bpp = WIDTH * 2, 2
            f.depth_units = DEPTH_UNITS_M
            f.profile = depth_profile.as_video_stream_profile()
            sensor = depth_sensor
        else:
            f = rs.software_motion_frame()
            vec = rs.vector()
            vec.x, vec.y, vec.z = GYRO if kind == "gyro" else ACCEL
            f.data = vec
            f.profile = (gyro_profile if kind == "gyro" else accel_profile).as_motion_stream_profile()
            sensor = motion_sensor
        f.timestamp = T0_MS + t_ms
        f.domain = rs.timestamp_domain.global_time
        f.frame_number = n + 1
        if kind == "depth":
            sensor.on_video_frame(f)
        else:
            sensor.on_motion_frame(f)

    depth_sensor.stop()
    motion_sensor.stop()
    depth_sensor.close()
    motion_sensor.close()
    # The bag is finished (index written) when the recorder is destroyed.
    del recorder
    print(f"wrote {path}: {DEPTH_FRAMES} depth frames {WIDTH}x{HEIGHT}, gyro {GYRO_HZ} Hz, accel {ACCEL_HZ} Hz")
    return 0


if __name__ == "__main__":
    sys.exit(main())
