#!/usr/bin/env python3
"""A camera grabber for `tabletcal serve --camera exec:...`: one RealSense frame
(colour, depth aligned to colour, intrinsics, depth scale) written as a
tabletcal capture folder (colour.png, depth.png, camera.json).

Works with any pyrealsense2 (librealsense 2.x), so it also drives the SR300
with librealsense 2.50 or older, which tabletcal's built-in driver (2.56)
cannot. Needs nothing but pyrealsense2 (no numpy, no OpenCV).

  tabletcal serve --camera 'exec:python3 server/realsense/grab.py --serial 123'

tabletcal appends the capture folder as the last argument. Exit status: 0 when
the folder is written, 1 when the camera failed (the reason on stderr), 2 for
bad arguments.
"""

import argparse
import json
import os
import struct
import sys
import time
import zlib


def png(path, width, height, rows, colour):
    """Writes an 8-bit RGB (colour) or 16-bit greyscale PNG from raw rows."""
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    depth, kind = (8, 2) if colour else (16, 0)
    header = struct.pack(">IIBBBBB", width, height, depth, kind, 0, 0, 0)
    raw = b"".join(b"\x00" + row for row in rows)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", header))
        f.write(chunk(b"IDAT", zlib.compress(raw, 6)))
        f.write(chunk(b"IEND", b""))


def colour_rows(frame, width, height, fmt, rs):
    data = bytes(frame.get_data())
    stride = frame.get_stride_in_bytes()
    if fmt == rs.format.rgb8:
        return [data[y * stride : y * stride + 3 * width] for y in range(height)]
    if fmt == rs.format.bgr8:
        rows = []
        for y in range(height):
            row = bytearray(data[y * stride : y * stride + 3 * width])
            row[0::3], row[2::3] = row[2::3], row[0::3]
            rows.append(bytes(row))
        return rows
    raise SystemExit("grab.py: the colour stream is %s, not RGB8 or BGR8" % fmt)


def depth_rows(frame, width, height):
    data = bytes(frame.get_data())
    stride = frame.get_stride_in_bytes()
    rows = []
    for y in range(height):
        values = struct.unpack_from("<%dH" % width, data, y * stride)
        rows.append(struct.pack(">%dH" % width, *values))
    return rows


def fail(message):
    sys.stderr.write("grab.py: %s\n" % message)
    sys.exit(1)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="the capture folder to write (tabletcal appends it)")
    p.add_argument("--serial", help="the camera's serial number (default: the only one)")
    p.add_argument("--playback", metavar="FILE.bag", help="play a recording instead of a camera")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--exposure", default="auto", help="`auto` or the colour sensor's exposure value")
    p.add_argument("--emitter", choices=["on", "off"], help="the IR projector")
    p.add_argument("--settle", type=int, default=15,
                   help="frames dropped first, for auto-exposure to settle (default 15)")
    a = p.parse_args()

    try:
        import pyrealsense2 as rs
    except ImportError as e:
        fail("cannot import pyrealsense2 (%s): pip install pyrealsense2, or build librealsense "
             "with -DBUILD_PYTHON_BINDINGS=ON" % e)

    cfg = rs.config()
    if a.playback:
        if not os.path.isfile(a.playback):
            fail("no recording at %s" % a.playback)
        cfg.enable_device_from_file(a.playback, repeat_playback=False)
        cfg.enable_stream(rs.stream.depth)
        cfg.enable_stream(rs.stream.color)
    else:
        devices = rs.context().query_devices()
        serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
        if not serials:
            fail("no RealSense camera found: is it plugged in (USB 3)?")
        if a.serial and a.serial not in serials:
            fail("no camera with serial number %s; connected: %s" % (a.serial, ", ".join(serials)))
        cfg.enable_device(a.serial or serials[0])
        cfg.enable_stream(rs.stream.depth, a.width, a.height, rs.format.z16, a.fps)
        cfg.enable_stream(rs.stream.color, a.width, a.height, rs.format.rgb8, a.fps)

    pipe = rs.pipeline()
    try:
        profile = pipe.start(cfg)
    except RuntimeError as e:
        fail("the streams did not start (%s): does the camera offer %dx%d at %d fps, "
             "on a USB 3 link?" % (e, a.width, a.height, a.fps))
    try:
        device = profile.get_device()
        if not a.playback:
            colour_sensor = None
            for s in device.query_sensors():
                if any(sp.stream_type() == rs.stream.color for sp in s.get_stream_profiles()):
                    colour_sensor = s
            if colour_sensor is not None and a.exposure != "auto":
                colour_sensor.set_option(rs.option.enable_auto_exposure, 0)
                colour_sensor.set_option(rs.option.exposure, float(a.exposure))
            if a.emitter:
                depth_sensor = device.first_depth_sensor()
                if not depth_sensor.supports(rs.option.emitter_enabled):
                    fail("this camera has no IR emitter: drop --emitter")
                depth_sensor.set_option(rs.option.emitter_enabled, 1.0 if a.emitter == "on" else 0.0)
        depth_scale = device.first_depth_sensor().get_depth_scale()
        align = rs.align(rs.stream.color)
        for _ in range(0 if a.playback else a.settle):
            pipe.wait_for_frames(5000)
        frames = align.process(pipe.wait_for_frames(5000))
        captured_ms = int(time.time() * 1000)
        colour = frames.get_color_frame()
        depth = frames.get_depth_frame()
        if not colour or not depth:
            fail("the frame set lacks a colour or a depth frame")
        vp = colour.get_profile().as_video_stream_profile()
        k = vp.get_intrinsics()
        width, height = colour.get_width(), colour.get_height()
        if (depth.get_width(), depth.get_height()) != (width, height):
            fail("the aligned depth is not the colour image's size")
        os.makedirs(a.out, exist_ok=True)
        png(os.path.join(a.out, "colour.png"), width, height,
            colour_rows(colour, width, height, vp.format(), rs), True)
        png(os.path.join(a.out, "depth.png"), width, height, depth_rows(depth, width, height), False)
        camera = {
            "intrinsics": {"width": width, "height": height,
                           "fx": k.fx, "fy": k.fy, "cx": k.ppx, "cy": k.ppy},
            "depth_scale_mm": depth_scale * 1000.0,
            "captured_at_unix_ms": captured_ms,
        }
        with open(os.path.join(a.out, "camera.json"), "w") as f:
            json.dump(camera, f, indent=2)
    except RuntimeError as e:
        fail(str(e))
    finally:
        pipe.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
