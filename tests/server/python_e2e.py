"""The server end to end from the Python client (Debian's /usr/bin/python3), against the
server program started on an ephemeral loopback port: every RPC, health and reflection,
the Python command line's output equal to `cathplan`'s, bad requests, a graceful
shutdown on SIGTERM with a request in flight, and mutual TLS with tokens (certificates
from scripts/make-certs.sh).

    PYTHONPATH=build/clients/python /usr/bin/python3 tests/server/python_e2e.py \\
        --server build/server/cathplan_test_server --cli build/cli/cathplan
"""

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import unittest

import grpc

from cathplan.v1 import cathplan_pb2 as pb
from cathplan_client import Client, PlanCancelled, read_token_file
from grpc_std import reflection_pb2, reflection_pb2_grpc

ARGS = None
SOURCE = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PRESSED = [0.05, -0.05, 0, 0.05, -0.05, 0.02]  # the tip on the plane, 0.78 mN


def start_server(tmp, *flags):
    """The server on port 0; returns (process, "127.0.0.1:port", stderr file)."""
    port_file = os.path.join(tmp, "port")
    if os.path.exists(port_file):
        os.remove(port_file)
    log = open(os.path.join(tmp, "server.log"), "w+")
    proc = subprocess.Popen([ARGS.server, "--listen", "127.0.0.1:0", "--port-file", port_file] + list(flags),
                            stdout=subprocess.DEVNULL, stderr=log)
    deadline = time.time() + 20
    while not os.path.exists(port_file):
        if proc.poll() is not None or time.time() > deadline:
            log.seek(0)
            raise RuntimeError("the server did not start: " + log.read())
        time.sleep(0.01)
    with open(port_file) as f:
        return proc, "127.0.0.1:" + f.read().strip(), log


def without_times(text):
    return "\n".join(line for line in text.splitlines() if '"solve_seconds"' not in line)


class PythonEndToEnd(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="cathplan-py-e2e-")
        models = os.path.join(cls.tmp, "models")
        os.mkdir(models)
        with open(os.path.join(SOURCE, "models", "paper-catheter.json")) as f:
            catheter = json.load(f)
        catheter["name"] = "preloaded"
        with open(os.path.join(models, "preloaded.json"), "w") as f:
            json.dump(catheter, f)
        free = dict(catheter, name="free")
        del free["surface"]
        cls.free_model = os.path.join(cls.tmp, "free.json")
        with open(cls.free_model, "w") as f:
            json.dump(free, f)
        # The contact layer's fields (contacts[], every multiplier, contact_force_gradients)
        # through both clients: a mesh chamber, and the paper catheter with body contacts.
        cls.chamber_model = os.path.join(SOURCE, "models", "chamber-catheter.json")
        body = json.loads(json.dumps(catheter))
        body["name"] = "body"
        body["surface"]["contacts"] = "body"
        body["surface"]["link_samples"] = 1
        cls.body_model = os.path.join(cls.tmp, "body.json")
        with open(cls.body_model, "w") as f:
            json.dump(body, f)
        cls.via = os.path.join(cls.tmp, "via.csv")
        with open(cls.via, "w") as f:
            f.write("# y1,y2 (m)\n-0.017,0.018\n-0.019,0.020\n-0.021,0.018\n")
        cls.proc, cls.target, cls.log = start_server(cls.tmp, "--models", models)
        cls.client = Client(cls.target, timeout=30)

    @classmethod
    def tearDownClass(cls):
        cls.client.close()
        cls.proc.send_signal(signal.SIGTERM)
        cls.proc.wait(timeout=30)
        cls.log.close()
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def cli(self, *args):
        return subprocess.run([ARGS.cli] + list(args), capture_output=True, text=True, timeout=120)

    def py_cli(self, *args):
        return subprocess.run([sys.executable, "-m", "cathplan_client", "--server", self.target] + list(args),
                              capture_output=True, text=True, timeout=120)

    def test_health_is_serving(self):
        self.assertEqual(self.client.health(), "SERVING")
        self.assertEqual(self.client.health("cathplan.v1.CatheterPlanner"), "SERVING")
        self.assertEqual(self.py_cli("health").stdout.strip(), "SERVING")

    def test_reflection_lists_and_describes_the_service(self):
        stub = reflection_pb2_grpc.ServerReflectionStub(self.client.channel)
        requests = [reflection_pb2.ServerReflectionRequest(list_services=""),
                    reflection_pb2.ServerReflectionRequest(file_containing_symbol="cathplan.v1.CatheterPlanner")]
        responses = list(stub.ServerReflectionInfo(iter(requests), timeout=10))
        names = {s.name for s in responses[0].list_services_response.service}
        self.assertIn("cathplan.v1.CatheterPlanner", names)
        self.assertIn("grpc.health.v1.Health", names)
        self.assertTrue(responses[1].file_descriptor_response.file_descriptor_proto)

    def test_command_line_output_equals_cathplans(self):
        for args in (["equilibrium", "paper-catheter", "--currents=0.05,-0.05,0,0.05,-0.05,0.02"],
                     ["equilibrium", self.free_model, "--currents=0.05,-0.05,0,0.05,-0.05,0.02"],
                     ["equilibrium", "paper-catheter", "--currents=0.05,-0.05,0,0.05,-0.05,0.02", "--solver", "ipopt"],
                     ["jacobian", "paper-catheter", "--currents=0.05,-0.05,0,0.05,-0.05,0.02"],
                     ["jacobian", self.free_model],
                     ["equilibrium", self.chamber_model, "--currents=-0.036,0.133,0.017,0.036,-0.149,-0.05"],
                     ["jacobian", self.chamber_model, "--currents=0.05,-0.05,0,0.05,-0.05,0.02"],
                     ["equilibrium", self.body_model, "--currents=0.05,-0.05,0,0.05,-0.05,0.02"],
                     ["jacobian", self.body_model, "--currents=0.05,-0.05,0,0.05,-0.05,0.02"],
                     ["plan", "paper-catheter", "--trajectory", "circle"],
                     ["plan", "paper-catheter", "--trajectory", "rhomboid", "--step", "0.001"],
                     ["plan", "paper-catheter", "--via", self.via]):
            with self.subTest(args=" ".join(args)):
                expected, got = self.cli(*args), self.py_cli(*args)
                self.assertEqual(got.returncode, expected.returncode, got.stderr)
                self.assertEqual(without_times(got.stdout), without_times(expected.stdout))
                if args[1] in (self.chamber_model, self.body_model):
                    answer = json.loads(got.stdout)
                    eq = answer.get("equilibrium", answer)
                    self.assertTrue(eq["contacts"], got.stdout[:400])
                    self.assertEqual(eq["contacts"][0]["point"], "tip")

    def test_command_line_bad_input_exits_2_naming_it(self):
        for args, words in ((["equilibrium", "paper-catheter", "--currents=0.3,0,0"], "currents must have"),
                            (["equilibrium", "no-such-model"], "no-such-model"),
                            (["plan", "paper-catheter"], "--trajectory")):
            with self.subTest(args=" ".join(args)):
                got = self.py_cli(*args)
                self.assertEqual(got.returncode, 2, got.stderr)
                self.assertEqual(self.cli(*args).returncode, 2)
                self.assertIn(words, got.stderr)

    def test_calibrate_answers_as_cathplan(self):
        plan = os.path.join(self.tmp, "plan.csv")
        self.assertEqual(self.cli("design-experiment", "paper-catheter", "--fit", "surface,stiffness",
                                  "--count", "10", "--out", plan).returncode, 0)
        with open(plan) as f:
            currents = [[float(x) for x in line.split(",")] for line in f.read().split()[1:]]
        # The nominal catheter's own tips, offset by a millimetre along z.
        results = self.client.equilibrium_batch("paper-catheter", currents, warm_start=True)
        obs = os.path.join(self.tmp, "obs.csv")
        with open(obs, "w") as f:
            f.write("u1,u2,u3,u4,u5,u6,x,y,z\n")
            for u, r in zip(currents, results):
                tip = list(r.tip)
                tip[2] += 1e-3 + 1e-5 * math.sin(len(f.name) + sum(u))
                f.write(",".join(repr(v) for v in u + tip) + "\n")
        args = ["calibrate", "paper-catheter", "--observations", obs, "--fit", "surface,stiffness"]
        expected, got = self.cli(*args), self.py_cli(*args)
        self.assertEqual(expected.returncode, 0, expected.stderr)
        self.assertEqual(got.returncode, 0, got.stderr)
        e, g = json.loads(expected.stdout), json.loads(got.stdout)
        for pe, pg in zip(e["parameters"], g["parameters"]):
            self.assertEqual(pe["name"], pg["name"])
            self.assertAlmostEqual(pe["value"], pg["value"], delta=1e-9 * (1 + abs(pe["value"])))
        self.assertLess(g["rms_after"], g["rms_before"])
        bad = self.py_cli("calibrate", "paper-catheter", "--observations", obs, "--fit", "stifness")
        self.assertEqual(bad.returncode, 2, bad.stderr)
        self.assertIn("unknown group 'stifness'", bad.stderr)

    def test_design_experiment_answers_as_cathplan(self):
        args = ["design-experiment", "paper-catheter", "--fit", "surface,stiffness", "--count", "8",
                "--candidates", "60", "--seed", "5"]
        expected, got = self.cli(*args), self.py_cli(*args)
        self.assertEqual(expected.returncode, 0, expected.stderr)
        self.assertEqual(got.returncode, 0, got.stderr)
        rows = lambda text: [[float(x) for x in line.split(",")] for line in text.split()[1:]]
        e, g = rows(expected.stdout), rows(got.stdout)
        self.assertEqual(len(g), 8)
        for ue, ug in zip(e, g):
            self.assertEqual(ue, ug)
        r = self.client.design_experiment("paper-catheter", 8, fit=["surface", "stiffness"], seed=5, candidates=60)
        self.assertEqual(r.status, pb.STATUS_OK, r.message)
        self.assertEqual([list(u.values) for u in r.currents], g)
        self.assertEqual([p.name for p in r.parameters][:3], ["surface.offset", "surface.slope1", "surface.slope2"])
        for p in r.parameters:
            self.assertTrue(p.identifiable, p.name)
            self.assertGreater(p.expected_standard_error, 0.0, p.name)
            self.assertIn("%.4g" % p.expected_standard_error, got.stderr)
        self.assertTrue(any(r.in_contact) and not all(r.in_contact))
        for bad, words in ((["--fit", "stifness"], "unknown group 'stifness'"), (["--count", "0"], "--count")):
            b = self.py_cli("design-experiment", "paper-catheter", "--count", "8", *bad)
            self.assertEqual(b.returncode, 2, b.stderr)
            self.assertIn(words, b.stderr)

    def test_stabilize_answers_as_cathplan(self):
        import tempfile
        from google.protobuf import json_format
        with open(os.path.join(SOURCE, "models", "paper-catheter.json")) as f:
            model = json.load(f)
        model["surface"]["friction"] = {"static": 0.3, "kinetic": 0.2}
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "friction.json")
            with open(path, "w") as f:
                json.dump(model, f)
            made = self.cli("equilibrium", path, "--currents=" + ",".join(map(str, PRESSED)))
            self.assertEqual(made.returncode, 0, made.stderr)
            eq = os.path.join(tmp, "eq.json")
            with open(eq, "w") as f:
                f.write(made.stdout)
            args = ["stabilize", path, "--currents=0.05,-0.048,0,0.05,-0.05,0.02", "--previous", eq,
                    "--flow-direction=1,0,0", "--flow-diameter", "0.003", "--max-current", "0.3"]
            expected, got = self.cli(*args), self.py_cli(*args)
            self.assertEqual(expected.returncode, 0, expected.stderr)
            self.assertEqual(got.returncode, 0, got.stderr)
            e, g = json.loads(expected.stdout), json.loads(got.stdout)
            for d in (e, g):
                d.pop("solve_seconds")
                d.pop("message")
                d["equilibrium"].pop("solve_seconds")
            self.assertEqual(e, g)
            self.assertLess(g["ratio"], 0.1 * g["start_ratio"])
            self.assertLess(g["tip_displacement"], 1e-4)
            self.assertGreater(g["flow"]["start_speed"], 0.0)
            r = self.client.stabilize(json_format.Parse(json.dumps(model), pb.Model()),
                                      currents=[0.05, -0.048, 0, 0.05, -0.05, 0.02], max_current=0.3,
                                      previous=json_format.Parse(made.stdout, pb.Equilibrium()))
            self.assertEqual(r.status, pb.STATUS_OK, r.message)
            self.assertEqual(list(r.currents), g["currents"])
            bad = self.py_cli("stabilize", path, "--currents=0.05,-0.05", "--flow-direction=1,0")
            self.assertEqual(bad.returncode, 2, bad.stderr)
            self.assertIn("--flow-direction", bad.stderr)

    def test_every_rpc(self):
        c = self.client
        with open(os.path.join(SOURCE, "models", "paper-catheter.json")) as f:
            from google.protobuf import json_format
            model = json_format.Parse(f.read(), pb.Model())
        model_id = c.put_model(model)
        self.assertEqual(len(model_id), 16)
        self.assertEqual(c.get_model(model_id), model)
        self.assertEqual(c.get_model("paper-catheter"), model)
        self.assertEqual(c.get_model("preloaded").name, "preloaded")
        by_id = c.equilibrium(model_id, PRESSED)
        inline = c.equilibrium(model, PRESSED)
        by_name = c.equilibrium("preloaded", PRESSED)
        self.assertEqual(by_id.status, pb.STATUS_OK)
        self.assertEqual(list(by_id.theta), list(inline.theta))
        self.assertEqual(list(by_id.theta), list(by_name.theta))
        warm = c.equilibrium(model_id, [0.051, -0.05, 0, 0.05, -0.05, 0.02], start_theta=by_id.theta)
        self.assertEqual(warm.status, pb.STATUS_OK)
        self.assertLess(warm.iterations, by_id.iterations)
        jac = c.jacobian(model_id, PRESSED)
        self.assertEqual((jac.quasistatic.rows, jac.quasistatic.cols), (27, 6))
        self.assertEqual(list(jac.equilibrium.theta), list(by_id.theta))
        batch = c.equilibrium_batch(model_id, [PRESSED, [0.051, -0.05, 0, 0.05, -0.05, 0.02]], warm_start=True)
        self.assertEqual([e.status for e in batch], [pb.STATUS_OK, pb.STATUS_OK])
        self.assertEqual(list(batch[0].theta), list(by_id.theta))
        progress = []
        request = pb.PlanRequest(model_id="paper-catheter",
                                 via_points=[pb.Point2(y1=-0.017, y2=0.018), pb.Point2(y1=-0.019, y2=0.02)])
        plan = c.plan(request, on_progress=progress.append)
        self.assertEqual(plan.status, pb.STATUS_OK, plan.message)
        self.assertTrue(progress)
        self.assertEqual(progress[0].step, 0)

    def test_bad_requests_are_rpc_errors_and_the_server_still_serves(self):
        c = self.client
        cases = ((lambda: c.equilibrium("paper-catheter", [0.3, 0, float("nan"), 0, 0, 0]),
                  grpc.StatusCode.INVALID_ARGUMENT, "currents[2] must be a finite number"),
                 (lambda: c.equilibrium("missing", []), grpc.StatusCode.NOT_FOUND, "'missing'"),
                 (lambda: c.plan(pb.PlanRequest(model_id="paper-catheter")), grpc.StatusCode.INVALID_ARGUMENT,
                  "via_points must not be empty"),
                 (lambda: c.equilibrium_batch("paper-catheter", [PRESSED] * 10000, timeout=0.05),
                  grpc.StatusCode.DEADLINE_EXCEEDED, "eadline"))
        for call, code, words in cases:
            with self.subTest(words=words):
                with self.assertRaises(grpc.RpcError) as caught:
                    call()
                self.assertEqual(caught.exception.code(), code)
                self.assertIn(words, caught.exception.details())
        with self.assertRaises(PlanCancelled):
            c.plan(pb.PlanRequest(model_id="paper-catheter", via_points=[pb.Point2(y1=-0.017, y2=0.018)]),
                   on_progress=lambda p: False)
        self.assertEqual(c.health(), "SERVING")
        self.assertEqual(c.equilibrium("paper-catheter", PRESSED).status, pb.STATUS_OK)


class MutualTlsAndTokens(unittest.TestCase):
    """The server with --tls-cert/--tls-key/--tls-client-ca and --token-file, from the
    Python package and its command line."""

    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.mkdtemp(prefix="cathplan-py-tls-")
        cls.pki = os.path.join(cls.tmp, "pki")
        subprocess.run(["bash", os.path.join(SOURCE, "scripts", "make-certs.sh"), cls.pki, "--test"],
                       check=True, capture_output=True)
        p = lambda name: os.path.join(cls.pki, name)  # noqa: E731
        cls.p = staticmethod(p)
        cls.proc, cls.target, cls.log = start_server(
            cls.tmp, "--tls-cert", p("server.pem"), "--tls-key", p("server.key"), "--tls-client-ca", p("ca.pem"),
            "--token-file", p("tokens"))
        cls.tls = ["--tls-ca", p("ca.pem"), "--tls-cert", p("client.pem"), "--tls-key", p("client.key")]

    @classmethod
    def tearDownClass(cls):
        cls.proc.send_signal(signal.SIGTERM)
        cls.proc.wait(timeout=30)
        cls.log.close()
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def client(self, token, ca="ca.pem", cert="client.pem", key="client.key"):
        return Client(self.target, timeout=10, tls_ca=self.p(ca), tls_cert=self.p(cert), tls_key=self.p(key),
                      token=token)

    def py_cli(self, *args, env=None):
        return subprocess.run([sys.executable, "-m", "cathplan_client", "--server", self.target] + list(args),
                              capture_output=True, text=True, timeout=60, env=env)

    def test_the_right_ca_certificate_and_token_are_answered(self):
        with self.client(read_token_file(self.p("query.token"))) as c:
            self.assertEqual(c.health(), "SERVING")
            self.assertEqual(c.equilibrium("paper-catheter", PRESSED).status, pb.STATUS_OK)
            with self.assertRaises(grpc.RpcError) as caught:
                c.put_model(c.get_model("paper-catheter"))
            self.assertEqual(caught.exception.code(), grpc.StatusCode.PERMISSION_DENIED)
            self.assertIn("token 'query' has the role query; PutModel needs admin", caught.exception.details())
        with self.client(read_token_file(self.p("admin.token"))) as c:
            model = c.get_model("paper-catheter")
            model.name = "from-python"
            self.assertEqual(len(c.put_model(model)), 16)

    def test_refusals(self):
        cases = ((dict(token=None), grpc.StatusCode.UNAUTHENTICATED, "this server needs a token"),
                 (dict(token="no-such-token-0123456789"), grpc.StatusCode.UNAUTHENTICATED, "not one of this server's"),
                 (dict(token=read_token_file(self.p("query.token")), ca="other-ca.pem"), grpc.StatusCode.UNAVAILABLE, ""),
                 (dict(token=read_token_file(self.p("query.token")), cert="expired-client.pem", key="expired-client.key"),
                  grpc.StatusCode.UNAVAILABLE, ""))
        os.environ.pop("CATHPLAN_TOKEN", None)  # token=None would read it
        for kwargs, code, words in cases:
            with self.subTest(**{k: v for k, v in kwargs.items() if k != "token"}):
                with self.client(**kwargs) as c:
                    with self.assertRaises(grpc.RpcError) as caught:
                        c.equilibrium("paper-catheter", PRESSED)
                    self.assertEqual(caught.exception.code(), code)
                    self.assertIn(words, caught.exception.details())
        with self.client(read_token_file(self.p("query.token"))) as c:
            self.assertEqual(c.equilibrium("paper-catheter", PRESSED).status, pb.STATUS_OK)

    def test_command_line_takes_tls_flags_and_a_token_file_or_the_environment(self):
        env = dict(os.environ)
        env.pop("CATHPLAN_TOKEN", None)
        args = ["equilibrium", "paper-catheter", "--currents=0.05,-0.05,0,0.05,-0.05,0.02"]
        with_file = self.py_cli(*self.tls, "--token-file", self.p("query.token"), *args, env=env)
        self.assertEqual(with_file.returncode, 0, with_file.stderr)
        self.assertEqual(json.loads(with_file.stdout)["status"], "STATUS_OK")
        env_token = dict(env, CATHPLAN_TOKEN=read_token_file(self.p("query.token")))
        with_env = self.py_cli(*self.tls, *args, env=env_token)
        self.assertEqual(with_env.returncode, 0, with_env.stderr)
        self.assertEqual(without_times(with_env.stdout), without_times(with_file.stdout))
        none = self.py_cli(*self.tls, *args, env=env)
        self.assertEqual(none.returncode, 3)
        self.assertIn("UNAUTHENTICATED: this server needs a token", none.stderr)
        put = self.py_cli(*self.tls, "--token-file", self.p("query.token"), "put-model",
                          os.path.join(SOURCE, "models", "paper-catheter.json"), env=env)
        self.assertEqual(put.returncode, 3)
        self.assertIn("PERMISSION_DENIED", put.stderr)
        # The server's token file is not a client's: refused before any call, naming the line.
        bad = self.py_cli(*self.tls, "--token-file", self.p("tokens"), "health", env=env)
        self.assertEqual(bad.returncode, 2)
        self.assertIn("line 2: a client's token file holds the token alone", bad.stderr)
        self.assertEqual(self.py_cli(*self.tls, "health", env=env).stdout.strip(), "SERVING")  # health is public


class GracefulShutdown(unittest.TestCase):
    def test_sigterm_finishes_the_request_in_flight_and_exits_0(self):
        tmp = tempfile.mkdtemp(prefix="cathplan-py-shutdown-")
        try:
            proc, target, log = start_server(tmp)
            client = Client(target, timeout=60)
            client.wait_ready(10)
            result = {}

            def batch():  # about a second of work
                currents = [[0.3 + 1e-5 * i, 0, 0, 0.3, 0, 0] for i in range(5000)]
                result["answers"] = client.equilibrium_batch("paper-catheter", currents)

            worker = threading.Thread(target=batch)
            worker.start()
            time.sleep(0.2)
            proc.send_signal(signal.SIGTERM)
            worker.join(timeout=60)
            self.assertEqual(proc.wait(timeout=60), 0)
            self.assertEqual(len(result.get("answers", [])), 5000)
            log.seek(0)
            text = log.read()
            log.close()
            self.assertIn("NOT_SERVING, finishing 1 requests in flight", text)
            self.assertIn("EquilibriumBatch", text)
            client.close()
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True, help="cathplan_test_server")
    parser.add_argument("--cli", required=True, help="cathplan")
    ARGS, rest = parser.parse_known_args()
    unittest.main(argv=[sys.argv[0]] + rest, verbosity=2)
