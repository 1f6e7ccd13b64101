"""The Track RPC from the Python client (Debian's /usr/bin/python3): the whole simulated
experiment of `cathplan track` run against the server (the controller there, the plant
here through the Equilibrium RPC on the TRUE model, the noise and the delay here with the
command line's own generator), compared with `cathplan track` on the same set-up; the
session API's bad input and its ends (cancel: the server's session freed).

    PYTHONPATH=build/clients/python /usr/bin/python3 tests/server/python_track_e2e.py \\
        --server build/server/cathplan_test_server --cli build/cli/cathplan
"""

import json
import os
import subprocess
import sys
import time

import grpc
from cathplan.v1 import cathplan_pb2 as pb
from cathplan_client import Client
from cathplan_client.track import PortableNormal, TrackSession, open_message

import served
from served import SOURCE, ServedTestCase


def shifted(model, t):
    """The model's base and plane translated by t (m): a plant whose offset is known."""
    m = json.loads(json.dumps(model))
    base = m.setdefault("base", {})
    p = base.get("position", [0.0, 0.0, 0.0])
    base["position"] = [p[i] + t[i] for i in range(3)]
    q = m["surface"]["plane"]["point"]
    m["surface"]["plane"]["point"] = [q[i] + t[i] for i in range(3)]
    m["name"] = model["name"] + "-shifted"
    return m


def softer(model, scale):
    """The model with every joint's stiffness scaled (README's 15 % softer plant)."""
    m = json.loads(json.dumps(model))
    for joint in m["joints"]:
        joint["stiffness"] = [scale * k for k in joint["stiffness"]]
    m["name"] = model["name"] + "-softer"
    return m


# `cathplan track`'s flags of the README's settled tables.
SETTLED = ["--task-space", "--settle-oracle", "--along-share", "1", "--estimate-jacobian", "--bias-walk-per-motion", "0.1",
           "--settle-iterations", "5"]


class ServedTrack(ServedTestCase):
    @classmethod
    def setUpClass(cls):
        cls.make_tmp("cathplan-py-track-")
        with open(os.path.join(SOURCE, "models", "paper-catheter.json")) as f:
            paper = json.load(f)
        cls.paper = paper
        cls.files = {}
        # Plants of the paper catheter shifted in its plane; a stiffer, shorter catheter of
        # our own with its own shifted plant.
        own = json.loads(json.dumps(paper))
        own["name"] = "stiff-short"
        for link in own["links"]:
            link["length"] = 0.97 * link.get("length", 0.0)
        for joint in own["joints"]:
            joint["stiffness"] = [1.1 * k for k in joint["stiffness"]]
        for name, model in (("shifted", shifted(paper, [0.0012, -0.0007, 0.0])),
                            ("shifted-b", shifted(paper, [-0.0008, 0.0005, 0.0])),
                            ("softer", softer(paper, 0.85)),
                            ("own", own), ("own-shifted", shifted(own, [0.0005, 0.0005, 0.0])),
                            ("own-softer", softer(own, 0.85))):
            path = os.path.join(cls.tmp, name + ".json")
            with open(path, "w") as f:
                json.dump(model, f)
            cls.files[name] = path
        cls.via = os.path.join(cls.tmp, "via.csv")
        with open(cls.via, "w") as f:
            f.write("-0.021,0.018\n-0.025,0.021\n-0.029,0.018\n")
        cls.serve()
        cls.client = cls.own(Client(cls.target, timeout=60))

    def both(self, *args):
        """`cathplan track ARGS` and `python3 -m cathplan_client track ARGS`: their runs."""
        cli_out, py_out = os.path.join(self.tmp, "cli.json"), os.path.join(self.tmp, "py.json")
        expected = subprocess.run([served.ARGS.cli, "track"] + list(args) + ["--out", cli_out],
                                  capture_output=True, text=True, timeout=120)
        got = subprocess.run([sys.executable, "-m", "cathplan_client", "--server", self.target, "track"] + list(args) +
                             ["--out", py_out], capture_output=True, text=True, timeout=240)
        self.assertEqual(got.returncode, expected.returncode, got.stderr + "\n--- cathplan:\n" + expected.stderr)
        with open(cli_out) as f:
            e = json.load(f)
        with open(py_out) as f:
            g = json.load(f)
        return e, g, got.stderr

    def assertSameRun(self, e, g, tol):
        """The same run: every step's currents, true tip, measurement, error, contact; the
        rms and max (m). `tol`: the largest difference allowed (0: bit for bit)."""
        self.assertEqual(g["status"], e["status"], g["message"])
        self.assertEqual(len(g["steps"]), len(e["steps"]))
        worst = 0.0
        for k, (se, sg) in enumerate(zip(e["steps"], g["steps"])):
            for field in ("currents", "true_tip", "measured_tip"):
                self.assertEqual(len(sg[field]), len(se[field]), (k, field))
                for a, b in zip(se[field], sg[field]):
                    worst = max(worst, abs(a - b))
            for field in ("true_surface", "desired"):
                for axis in ("y1", "y2"):
                    worst = max(worst, abs(se[field][axis] - sg[field][axis]))
            worst = max(worst, abs(se["error"] - sg["error"]))
            self.assertEqual(sg["in_contact"], se["in_contact"], k)
            self.assertEqual(sg["via_index"], se["via_index"], k)
        self.assertLessEqual(worst, tol)
        self.assertLessEqual(abs(g["rms_error"] - e["rms_error"]), tol)
        self.assertLessEqual(abs(g["max_error"] - e["max_error"]), tol)
        return worst

    def test_the_python_experiment_gets_cathplan_tracks_errors(self):
        f = self.files
        cases = (
            # Zero noise and a fixed delay: the exact comparison.
            ["paper-catheter", "--plant", f["shifted"], "--trajectory", "circle", "--noise", "0", "--delay", "1"],
            # Noise: the same draws on both sides (PortableNormal), so again the same run.
            ["paper-catheter", "--plant", f["shifted"], "--trajectory", "circle", "--noise", "2e-4", "--seed", "5"],
            ["paper-catheter", "--plant", f["shifted-b"], "--trajectory", "rhomboid", "--noise", "1e-4",
             "--delay", "2", "--horizon", "5", "--seed", "7"],
            ["paper-catheter", "--plant", f["shifted"], "--trajectory", "rectangle", "--open-loop",
             "--period-steps", "2"],
            [f["own"], "--plant", f["own-shifted"], "--via", self.via, "--noise", "1.5e-4", "--gain", "0.6",
             "--seed", "3"],
        )
        for args in cases:
            with self.subTest(args=" ".join(os.path.basename(a) for a in args)):
                e, g, stderr = self.both(*args)
                self.assertEqual(e["status"], "STATUS_OK", e["message"])
                worst = self.assertSameRun(e, g, 1e-12)
                self.assertGreater(len(e["steps"]), 20)
                self.assertIn("Track round trip p50", stderr)
                print("  %s: %d steps, rms %.4f mm (cathplan) %.4f mm (python), largest difference %.1e m"
                      % (" ".join(os.path.basename(a) for a in args[:4]), len(e["steps"]), 1e3 * e["rms_error"],
                         1e3 * g["rms_error"], worst), file=sys.stderr)

    def test_the_task_space_law_served_gets_cathplan_tracks_errors(self):
        # `--task-space` (and the settle, its positioning simulated on the server as the
        # command line simulates it): the same controller code on both sides, so the same run.
        f = self.files
        cases = (
            ["paper-catheter", "--plant", f["shifted"], "--trajectory", "circle", "--task-space", "--seed", "4"],
            ["paper-catheter", "--plant", f["softer"], "--trajectory", "circle", "--seed", "2"] + SETTLED,
            ["paper-catheter", "--plant", f["softer"], "--trajectory", "rhomboid", "--delay", "2", "--seed", "6",
             "--hold-force"] + SETTLED,
            [f["own"], "--plant", f["own-shifted"], "--via", self.via, "--task-space", "--noise", "1e-4",
             "--estimate-jacobian", "--seed", "8"],
            [f["own"], "--plant", f["own-softer"], "--trajectory", "rectangle", "--noise", "1.5e-4", "--seed", "3"]
            + SETTLED,
        )
        for args in cases:
            with self.subTest(args=" ".join(os.path.basename(a) for a in args)):
                e, g, stderr = self.both(*args)
                self.assertEqual(e["status"], "STATUS_OK", e["message"])
                worst = self.assertSameRun(e, g, 1e-12)
                self.assertGreater(len(e["steps"]), 20)
                if "--settle-oracle" in args:  # the settle ran: the path starts after it
                    self.assertGreater(e["first_path_step"], 5)
                    self.assertEqual(g["first_path_step"], e["first_path_step"])
                print("  %s: %d steps, rms %.4f / max %.4f mm (cathplan) %.4f / %.4f mm (python), largest difference %.1e m"
                      % (" ".join(os.path.basename(a) for a in args[:5]), len(e["steps"]), 1e3 * e["rms_error"],
                         1e3 * e["max_error"], 1e3 * g["rms_error"], 1e3 * g["max_error"], worst), file=sys.stderr)

    def test_noisy_runs_close_the_loop_through_the_server(self):
        # Statistics over seeds: the served closed loop beats the served open loop on a
        # millimetre-scale mismatch, seed after seed.
        f = self.files
        closed, opened = [], []
        for seed in (11, 12, 13):
            args = ["paper-catheter", "--plant", f["shifted"], "--trajectory", "circle", "--seed", str(seed)]
            _, g, _ = self.both(*args)
            closed.append(g["rms_error"])
            _, g, _ = self.both(*(args + ["--open-loop"]))
            opened.append(g["rms_error"])
        for c, o in zip(closed, opened):
            self.assertLess(c, 0.3e-3)
            self.assertGreater(o, 1e-3)
        print("  circle, 0.2 mm noise, seeds 11-13: closed rms %s mm, open %s mm"
              % (", ".join("%.3f" % (1e3 * c) for c in closed), ", ".join("%.3f" % (1e3 * o) for o in opened)),
              file=sys.stderr)

    def test_the_portable_normal_is_the_command_lines(self):
        # Independent truth: the draws that `cathplan track` adds, read back from its run
        # (measured - true tip of the step `delay` before) with zero mismatch.
        args = ["paper-catheter", "--plant", "paper-catheter", "--trajectory", "circle", "--noise", "1e-4",
                "--delay", "0", "--seed", "42"]
        out = os.path.join(self.tmp, "draws.json")
        r = subprocess.run([served.ARGS.cli, "track"] + args + ["--out", out], capture_output=True, text=True, timeout=120)
        self.assertEqual(r.returncode, 0, r.stderr)
        with open(out) as f:
            run = json.load(f)
        normal = PortableNormal(42)
        for s in run["steps"][:50]:
            draw = normal.next3(1e-4)
            for a in range(3):
                self.assertEqual(s["measured_tip"][a], s["true_tip"][a] + draw[a])

    def test_bad_input_and_a_cancelled_session(self):
        c = self.client
        for message, words in ((open_message("paper-catheter", trajectory="circle", gain=3.0), "open.gain"),
                               (open_message("paper-catheter", trajectory="circle", hold_force=True),
                                "open.hold_force needs open.task_space"),
                               (open_message("paper-catheter", trajectory="circle", settle_plant="paper-catheter"),
                                "open.settle needs open.task_space or open.open_loop"),
                               (open_message("paper-catheter", trajectory="circle", task_space=True,
                                             settle_currents=[0.0]), "open.settle.currents must have exactly 6"),
                               (open_message("paper-catheter", trajectory="circle", task_space=True,
                                             press_margin=-1.0), "open.press_margin"),
                               (open_message("no-such", trajectory="circle"), "'no-such'"),
                               (open_message("paper-catheter", trajectory="square"), "open.trajectory 'square'")):
            with self.subTest(words=words):
                with self.assertRaises(grpc.RpcError) as caught:
                    TrackSession(c, message)
                self.assertIn(words, caught.exception.details())
        # The command line's flags: bad input is exit 2, naming the flag.
        for flags, words in ((["--settle-oracle"], "--settle-oracle needs --task-space or --open-loop"),
                             (["--task-space", "--settle"], "--settle (on measurements) is not served yet"),
                             (["--task-space", "--settle-oracle", "--settle-iterations", "-1"],
                              "--settle-iterations must be >= 0"),
                             (["--task-space", "--force-band", "1"], "--force-band must have 2 numbers")):
            with self.subTest(flags=flags):
                r = subprocess.run([sys.executable, "-m", "cathplan_client", "--server", self.target, "track",
                                    "paper-catheter", "--plant", "paper-catheter", "--trajectory", "circle"] + flags,
                                   capture_output=True, text=True, timeout=60)
                self.assertEqual(r.returncode, 2, r.stderr)
                self.assertIn(words, r.stderr)
        session = TrackSession(c, open_message("paper-catheter", trajectory="circle"))
        self.assertEqual(session.started.status, pb.STATUS_OK)
        command = session.step([-0.025, 0.018, 0.0])
        self.assertEqual(command.step, 1)
        with self.assertRaises(grpc.RpcError) as caught:
            session.step([0.0, 0.0])
        self.assertEqual(caught.exception.code(), grpc.StatusCode.INVALID_ARGUMENT)
        self.assertIn("measurement.tip must have exactly 3", caught.exception.details())
        session = TrackSession(c, open_message("paper-catheter", trajectory="circle"))
        session.step(None)
        session.cancel()
        # The server still serves, and a fresh session runs.
        session = TrackSession(c, open_message("paper-catheter", trajectory="rhomboid"))
        self.assertGreater(session.started.num_steps, 10)
        session.step([-0.025, 0.018, 0.0])
        session.close()

    def test_a_client_that_dies_mid_run_ends_its_session(self):
        # A client process killed mid-run (no cancel, no close): the server's session ends
        # CANCELLED (its log line), and the server serves on. The model-based law after 3
        # steps, and a task-space settled session in its settle (step 3) and on its path.
        sessions = (("", 3),
                    (", task_space=True, estimate_jacobian=True, settle_plant='paper-catheter', settle_iterations=5", 3),
                    (", task_space=True, settle_plant='paper-catheter', settle_iterations=2", 40))
        for options, steps in sessions:
            with self.subTest(options=options, steps=steps):
                with open(os.path.join(self.tmp, "server.log")) as f:  # not self.log: its offset is the server's
                    start = len(f.read())
                script = ("import sys, time\n"
                          "from cathplan_client import Client\n"
                          "from cathplan_client.track import TrackSession, open_message\n"
                          "c = Client(sys.argv[1])\n"
                          "s = TrackSession(c, open_message('paper-catheter', trajectory='circle'%s))\n"
                          "for k in range(%d):\n"
                          "    s.step([-0.025, 0.018, 0.0])\n"
                          "print('stepped', s.next_phase, flush=True)\n"
                          "time.sleep(60)\n") % (options, steps)
                child = subprocess.Popen([sys.executable, "-c", script, self.target], stdout=subprocess.PIPE, text=True)
                line = child.stdout.readline().split()
                self.assertEqual(line[0], "stepped")
                if options and steps > 3:  # past the settle: on the path
                    self.assertEqual(int(line[1]), pb.TRACK_PHASE_RUN)
                elif options:
                    self.assertNotEqual(int(line[1]), pb.TRACK_PHASE_RUN)
                child.kill()
                child.wait(timeout=30)
                child.stdout.close()
                words = "the client cancelled the track session (after %d of" % steps
                deadline = time.time() + 20
                text = ""
                while time.time() < deadline:
                    with open(os.path.join(self.tmp, "server.log")) as f:
                        text = f.read()[start:]
                    if words in text:
                        break
                    time.sleep(0.05)
                self.assertIn("Track 0 B CANCELLED", text)
                self.assertIn(words, text)
        session = TrackSession(self.client, open_message("paper-catheter", trajectory="circle"))
        self.assertEqual(session.started.status, pb.STATUS_OK)
        session.cancel()


if __name__ == "__main__":
    served.main()
