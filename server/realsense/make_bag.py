#!/usr/bin/env python3
"""Records a RealSense .bag from synthetic frames with the SDK's own recorder.

A librealsense *software device* (serial number 'tabletcal-synthetic') gets a
depth sensor and a colour sensor with the streams, intrinsics, depth units and
depth-to-colour extrinsics given below; a pipeline records it with
`config.enable_record_to_file`, and the frames fed to the software sensors go
through the SDK's recorder into the file. Played back (`--camera bag:FILE`),
the SDK aligns depth to colour exactly as it does for a camera, so the tests
can compare what comes out with what went in (`scene` in --describe).

Usage: make_bag.py OUT.bag [--frames N] [--colour-rgb FILE]
       make_bag.py --describe     prints the scene as JSON (what the tests check)
--colour-rgb replaces the gradient with raw 640x480 RGB8 bytes from FILE (a
simulated view of the tablet, say), and the depth with the plane alone (the
tablet is flat).
Needs only pyrealsense2 (no numpy).
"""

import argparse
import json
import struct
import sys
import threading
import time

SERIAL = "tabletcal-synthetic"
WIDTH, HEIGHT, FPS = 640, 480, 30
# The colour camera (its intrinsics are the capture's intrinsics).
COLOUR = {"fx": 615.0, "fy": 615.5, "ppx": 321.5, "ppy": 238.25}
# The depth camera: a wider field of view, another centre, as on a D435.
DEPTH = {"fx": 390.0, "fy": 390.0, "ppx": 320.0, "ppy": 240.0}
# Depth-to-colour: colour sits 15 mm along +x of depth.
TRANSLATION_M = [0.015, 0.0, 0.0]
DEPTH_UNITS_M = 0.0001
PLANE_MM = 400.0
# A box nearer the camera, in depth pixels [x0, x1) × [y0, y1).
BOX = {"x0": 200, "x1": 260, "y0": 200, "y1": 260, "mm": 300.0}


def scene():
    return {
        "serial": SERIAL,
        "width": WIDTH,
        "height": HEIGHT,
        "colour": COLOUR,
        "depth": DEPTH,
        "translation_m": TRANSLATION_M,
        "depth_units_m": DEPTH_UNITS_M,
        "plane_mm": PLANE_MM,
        "box": BOX,
    }


def colour_rgb(x, y):
    """The colour of pixel (x, y): a gradient any misplacement would show."""
    return (x * 255 // (WIDTH - 1), y * 255 // (HEIGHT - 1), (x + 2 * y) % 256)


def colour_pixels():
    out = bytearray(WIDTH * HEIGHT * 3)
    i = 0
    for y in range(HEIGHT):
        for x in range(WIDTH):
            out[i : i + 3] = bytes(colour_rgb(x, y))
            i += 3
    return bytes(out)


def depth_pixels(with_box=True):
    plane = round(PLANE_MM / (DEPTH_UNITS_M * 1000.0))
    near = round(BOX["mm"] / (DEPTH_UNITS_M * 1000.0))
    row_plain = struct.pack("<%dH" % WIDTH, *([plane] * WIDTH))
    row_box = struct.pack(
        "<%dH" % WIDTH,
        *[near if BOX["x0"] <= x < BOX["x1"] else plane for x in range(WIDTH)],
    )
    return b"".join(
        row_box if with_box and BOX["y0"] <= y < BOX["y1"] else row_plain
        for y in range(HEIGHT)
    )


def intrinsics(rs, k):
    i = rs.intrinsics()
    i.width, i.height = WIDTH, HEIGHT
    i.fx, i.fy, i.ppx, i.ppy = k["fx"], k["fy"], k["ppx"], k["ppy"]
    i.model = rs.distortion.brown_conrady
    i.coeffs = [0.0] * 5
    return i


def record(path, frames, colour=None):
    import pyrealsense2 as rs

    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "tabletcal synthetic D4xx")
    dev.register_info(rs.camera_info.serial_number, SERIAL)
    dev.register_info(rs.camera_info.product_line, "D400")
    depth_sensor = dev.add_sensor("Stereo Module")
    colour_sensor = dev.add_sensor("RGB Camera")

    def add_stream(sensor, kind, uid, bpp, fmt, k):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = WIDTH, HEIGHT, FPS, bpp, fmt
        vs.intrinsics = intrinsics(rs, k)
        return sensor.add_video_stream(vs)

    depth_profile = add_stream(depth_sensor, rs.stream.depth, 0, 2, rs.format.z16, DEPTH)
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)

    colour_profile = add_stream(colour_sensor, rs.stream.color, 1, 3, rs.format.rgb8, COLOUR)

    e = rs.extrinsics()
    e.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    e.translation = TRANSLATION_M
    depth_profile.register_extrinsics_to(colour_profile, e)

    # The SDK's recorder wraps the device: every frame its sensors deliver
    # goes into the file (the pipeline cannot record a software device: the
    # context does not list them in 2.56).
    rec = rs.recorder(path, dev)
    sensors = {s.get_info(rs.camera_info.name): s for s in rec.query_sensors()}
    arrived = []
    all_arrived = threading.Condition()

    def on_frame(f):
        with all_arrived:
            arrived.append(f.get_frame_number())
            all_arrived.notify_all()

    for name, profile in (("Stereo Module", depth_profile), ("RGB Camera", colour_profile)):
        sensors[name].open(profile)
        sensors[name].start(on_frame)

    depth = depth_pixels(with_box=colour is None)
    colour = colour or colour_pixels()
    t0 = time.time() * 1000.0
    for n in range(frames):
        ts = t0 + n * 1000.0 / FPS
        for sensor, profile, pixels, bpp in (
            (depth_sensor, depth_profile, depth, 2),
            (colour_sensor, colour_profile, colour, 3),
        ):
            f = rs.software_video_frame()
            f.pixels = pixels
            f.bpp = bpp
            f.stride = WIDTH * bpp
            f.timestamp = ts
            f.domain = rs.timestamp_domain.system_time
            f.frame_number = n
            f.profile = profile.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = DEPTH_UNITS_M
            sensor.on_video_frame(f)
    with all_arrived:
        all_arrived.wait_for(lambda: len(arrived) >= 2 * frames, timeout=10.0)
    if len(arrived) < 2 * frames:
        raise SystemExit(f"only {len(arrived)} of {2 * frames} frames reached the recorder")
    for s in sensors.values():
        s.stop()
        s.close()
    # The file is complete once the recorder is gone.
    del sensors, rec


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", nargs="?", help="the .bag file to write")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--describe", action="store_true", help="print the scene as JSON")
    p.add_argument("--colour-rgb", metavar="FILE", help="raw 640x480 RGB8 bytes for the colour stream")
    a = p.parse_args()
    if a.describe:
        json.dump(scene(), sys.stdout, indent=2)
        print()
        return 0
    if not a.out:
        p.error("give OUT.bag or --describe")
    colour = None
    if a.colour_rgb:
        with open(a.colour_rgb, "rb") as f:
            colour = f.read()
        if len(colour) != WIDTH * HEIGHT * 3:
            p.error("%s has %d bytes, not %d (640x480 RGB8)" % (a.colour_rgb, len(colour), WIDTH * HEIGHT * 3))
    record(a.out, a.frames, colour)
    return 0


if __name__ == "__main__":
    sys.exit(main())
