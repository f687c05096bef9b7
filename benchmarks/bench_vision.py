"""Timings of the vision front end on one core, against the targets of the project.

* rendering: frames per second of one 320x240 panoramic image (leader + one follower scene);
* detection: frames per second of the HSV blob detector on a 320x240 image;
* vision in the loop: the 70 s experiment of Sec. V-B (T_c = 0.1 s, one leader, one follower:
  700 steps x 2 cameras) measured through ``VisionSensor.measure`` along a formation trajectory
  (the EKF and controller add well under a millisecond per step and are timed elsewhere).

Run as ``python benchmarks/bench_vision.py`` (``--quick`` for fewer repetitions).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from omniform.geometry import follower_poses_from_polar  # noqa: E402
from omniform.sensing.camera import RenderOptions, render_view, scene_objects  # noqa: E402
from omniform.vision import ColorClass, VisionSensor, detect_blobs, detector_params_for  # noqa: E402

D = np.array([0.2])
S_DES = np.array([[0.5, 5 * np.pi / 4, 0.0]])
NOISY = RenderOptions(noise_sigma=8.0, blur_sigma=0.7, brightness_jitter=0.1, gradient=0.2)


def _best_rate(fn, repeats, rounds=5):
    """Best of ``rounds`` of ``repeats`` calls, in calls per second (least disturbed round)."""
    best = np.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return 1.0 / best


def _trajectory(steps, dt=0.1):
    """Leader on a straight tract then an arc, follower held at s = (0.5, 5 pi/4, 0)."""
    t = np.arange(steps) * dt
    omega = np.where(t < 20.0, 0.0, 0.1)
    theta = np.concatenate([[0.0], np.cumsum(omega[:-1] * dt)])
    v = 0.1
    x = np.concatenate([[0.0], np.cumsum(v * np.cos(theta[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(v * np.sin(theta[:-1]) * dt)])
    leader = np.column_stack([x, y, theta])
    followers = follower_poses_from_polar(leader, np.broadcast_to(S_DES, (steps, 1, 3)), D)
    return leader, followers


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    reps = 100 if args.quick else 500

    sensor = VisionSensor(d=D)
    noisy_sensor = VisionSensor(d=D, render_options=NOISY)
    leader, followers = _trajectory(700)
    k = 300
    objs = scene_objects(leader[k], followers[k], D, sensor.robot_looks)
    cam = sensor.cameras[0]
    rng = np.random.default_rng(0)
    render_clean = _best_rate(lambda: render_view(cam, leader[k], objs, observer_index=0), reps)
    render_noisy = _best_rate(
        lambda: render_view(cam, leader[k], objs, NOISY, rng, observer_index=0), max(reps // 5, 20)
    )

    frames = noisy_sensor.render(leader[k], followers[k], np.random.default_rng(1))
    leader_classes = [ColorClass.from_bgr(sensor.robot_looks[1].body_bgr),
                      ColorClass.from_bgr(sensor.robot_looks[1].marker_bgr)]
    follower_classes = [ColorClass.from_bgr(sensor.robot_looks[0].body_bgr)]
    p0 = detector_params_for(sensor.cameras[0])
    p1 = detector_params_for(sensor.cameras[1])
    det_leader = _best_rate(
        lambda: detect_blobs(frames[0], leader_classes, cam.principal_point, 0.0, p0), reps * 2
    )
    det_follower = _best_rate(
        lambda: detect_blobs(frames[1], follower_classes, sensor.cameras[1].principal_point, 0.0, p1),
        reps * 2,
    )

    def run_loop(s, with_rng):
        rngs = [np.random.default_rng(2)] if with_rng else None
        t0 = time.perf_counter()
        for j in range(leader.shape[0]):
            m = s.measure(leader[j : j + 1], followers[j : j + 1], None, rngs)
        return time.perf_counter() - t0, m

    loop_clean, _ = min((run_loop(sensor, False) for _ in range(1 if args.quick else 3)), key=lambda r: r[0])
    loop_noisy, _ = run_loop(noisy_sensor, True)

    rows = [
        ("render 320x240, no image noise", f"{render_clean:8.0f} frames/s", ">= 200 frames/s", render_clean >= 200),
        ("render 320x240, noise+blur+lighting", f"{render_noisy:8.0f} frames/s", ">= 200 frames/s", render_noisy >= 200),
        ("detect leader image (2 colours)", f"{det_leader:8.0f} frames/s", ">= 1000 frames/s", det_leader >= 1000),
        ("detect follower image (1 colour)", f"{det_follower:8.0f} frames/s", ">= 1000 frames/s", det_follower >= 1000),
        ("70 s experiment sensing, clean", f"{loop_clean:8.2f} s", "< 10 s", loop_clean < 10),
        ("70 s experiment sensing, noisy", f"{loop_noisy:8.2f} s", "< 10 s", loop_noisy < 10),
        ("  per closed-loop step, clean", f"{loop_clean / 700 * 1e3:8.2f} ms", "< 14.3 ms", loop_clean / 700 < 10 / 700),
        ("  per closed-loop step, noisy", f"{loop_noisy / 700 * 1e3:8.2f} ms", "< 14.3 ms", loop_noisy / 700 < 10 / 700),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"vision front end, one core (cv2.setNumThreads(1)), OpenCV {cv2.__version__}")
    print(f"{'benchmark':<{w}}  {'measured':>18}  {'target':>16}  ok")
    print("-" * (w + 44))
    for name, val, target, ok in rows:
        print(f"{name:<{w}}  {val:>18}  {target:>16}  {'yes' if ok else 'NO'}")
    return 0 if all(r[3] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
