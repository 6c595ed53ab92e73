"""The classical hand-eye baseline of `tabletcal compare-classical`, run by
OpenCV itself so that the baseline is the reference implementation, not a
re-implementation: the tablet's pose in each capture by cv2.solvePnP (the
landmark grid's page points in mm on the screen plane against their pixels),
then cv2.calibrateHandEye with each of its methods.

Reads one JSON object on standard input:
  {"camera_matrix": [[fx,0,cx],[0,fy,cy],[0,0,1]],
   "captures": [{"object_points": [[x,y,0],...], "image_points": [[u,v],...],
                 "hand_rotation": 3x3, "hand_translation": [x,y,z]}, ...],
   "methods": ["tsai", "park", "horaud", "andreff", "daniilidis"]}
(the hand pose is gripper->base: the hand frame in the base frame, mm), and
writes one JSON object on standard output:
  {"opencv": "4.10.0",
   "pnp": [{"rotation": 3x3, "translation": [...], "rms_px": r}, ...],
   "hand_eye": {"tsai": {"rotation": 3x3, "translation": [...]}
                        or {"error": "..."}, ...}}
where each PnP pose is target->camera (the tablet page's frame in the camera
frame) and each hand-eye result is camera->gripper (the camera in the hand
frame). Exits 2 with a message on standard error when the input is bad.
"""

import json
import sys

try:
    import cv2
    import numpy as np
except ImportError as e:  # pragma: no cover - reported to the caller
    sys.stderr.write(
        "handeye.py needs OpenCV's Python bindings and numpy (%s): "
        "pip install -r server/scripts/requirements.txt\n" % e
    )
    sys.exit(3)

METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}


def pnp(capture, k):
    obj = np.asarray(capture["object_points"], dtype=np.float64).reshape(-1, 1, 3)
    img = np.asarray(capture["image_points"], dtype=np.float64).reshape(-1, 1, 2)
    if len(obj) != len(img) or len(obj) < 4:
        raise ValueError("a capture needs at least 4 matched points")
    # A planar target: IPPE's closed form, then Levenberg-Marquardt to
    # convergence (the default stopping rule stops at float precision).
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise ValueError("solvePnP failed")
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-15)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, None, rvec, tvec, criteria)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, k, None)
    rms = float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=2))))
    r, _ = cv2.Rodrigues(rvec)
    return r, tvec.reshape(3), rms


def main():
    try:
        job = json.load(sys.stdin)
        k = np.asarray(job["camera_matrix"], dtype=np.float64)
        captures = job["captures"]
        methods = job.get("methods", list(METHODS))
    except (ValueError, KeyError, TypeError) as e:
        sys.stderr.write("handeye.py: bad input: %s\n" % e)
        sys.exit(2)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        sys.stderr.write("handeye.py: unknown methods %s\n" % unknown)
        sys.exit(2)
    out = {"opencv": cv2.__version__, "pnp": [], "hand_eye": {}}
    r_target, t_target, r_hand, t_hand = [], [], [], []
    for i, c in enumerate(captures):
        try:
            r, t, rms = pnp(c, k)
        except (ValueError, KeyError, cv2.error) as e:
            sys.stderr.write("handeye.py: capture %d: %s\n" % (i, e))
            sys.exit(2)
        out["pnp"].append({"rotation": r.tolist(), "translation": t.tolist(), "rms_px": rms})
        r_target.append(r)
        t_target.append(t.reshape(3, 1))
        r_hand.append(np.asarray(c["hand_rotation"], dtype=np.float64))
        t_hand.append(np.asarray(c["hand_translation"], dtype=np.float64).reshape(3, 1))
    for name in methods:
        try:
            r, t = cv2.calibrateHandEye(
                r_hand, t_hand, r_target, t_target, method=METHODS[name]
            )
            if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
                raise ValueError("non-finite result")
            out["hand_eye"][name] = {
                "rotation": r.tolist(),
                "translation": t.reshape(3).tolist(),
            }
        except (cv2.error, ValueError) as e:
            out["hand_eye"][name] = {"error": str(e).strip()}
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
