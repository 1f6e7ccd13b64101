"""Writes the seeds of the request fuzzer (tests/fuzz/request_fuzzer.cc) to
tests/fuzz/request_corpus/: a valid request of every method of cathplan.v1.CatheterPlanner
with each kind of credentials, and a few broken ones. The input format is the fuzzer's:
byte 0 the method's index, byte 1 the credentials (0 none, 1 query, 2 admin, 3 a
byte-counted token of the input's own), then the request.

    PYTHONPATH=build/clients/python /usr/bin/python3 tests/fuzz/make_request_seeds.py
"""

import json
import os

from google.protobuf import json_format

from cathplan.v1 import cathplan_pb2 as pb

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.dirname(os.path.dirname(HERE))
OUT = os.path.join(HERE, "request_corpus")
PRESSED = [0.05, -0.05, 0, 0.05, -0.05, 0.02]


def main():
    with open(os.path.join(SOURCE, "models", "paper-catheter.json")) as f:
        catheter = json_format.Parse(f.read(), pb.Model())
    small = json.loads(json_format.MessageToJson(catheter, preserving_proto_field_name=True))
    small["links"] = small["links"][:3]
    small["joints"] = small["joints"][:2]
    small["actuators"] = small["actuators"][:1]
    small["actuators"][0]["link"] = 2
    small_model = json_format.Parse(json.dumps(small), pb.Model(), ignore_unknown_fields=True)
    via = [pb.Point2(y1=-0.017, y2=0.018), pb.Point2(y1=-0.0172, y2=0.0182)]
    requests = {
        "Equilibrium": [pb.EquilibriumRequest(model_id="paper-catheter", currents=PRESSED),
                        pb.EquilibriumRequest(model=catheter, currents=PRESSED, solver=pb.SOLVER_NEWTON),
                        pb.EquilibriumRequest(model=small_model, currents=[0.1, 0, 0])],
        "Jacobian": [pb.JacobianRequest(model_id="paper-catheter", currents=PRESSED)],
        "Plan": [pb.PlanRequest(model_id="paper-catheter", via_points=via, max_steps=20)],
        "PutModel": [pb.PutModelRequest(model=catheter), pb.PutModelRequest(model=small_model)],
        "GetModel": [pb.GetModelRequest(model_id="paper-catheter")],
        "EquilibriumBatch": [pb.EquilibriumBatchRequest(
            model_id="paper-catheter", warm_start=True,
            currents=[pb.CurrentVector(values=PRESSED), pb.CurrentVector(values=[0.051] + PRESSED[1:])])],
        "Calibrate": [pb.CalibrateRequest(
            model_id="paper-catheter", fit=["surface"], noise=1e-4,
            observations=[pb.Observation(currents=PRESSED, tip=[-0.017, 0.018, 0.03]),
                          pb.Observation(currents=[0.051] + PRESSED[1:], tip=[-0.0172, 0.0182, 0.03])])],
        "Replay": [pb.ReplayRequest(
            model_id="paper-catheter",
            plan=pb.Plan(steps=[pb.PlanStep(currents=PRESSED, tip=[-0.017, 0.018, 0.03]),
                                pb.PlanStep(currents=[0.051] + PRESSED[1:], tip=[-0.0172, 0.0182, 0.03])]))],
        "DesignExperiment": [pb.DesignExperimentRequest(model_id="paper-catheter", fit=["stiffness"], count=3,
                                                        candidates=6, seed=2),
                             pb.DesignExperimentRequest(model=small_model, fit=["stiffness", "moment"], count=2,
                                                        candidates=4, max_current=0.1)],
        "Stabilize": [pb.StabilizeRequest(model_id="paper-catheter", currents=PRESSED, max_iterations=3),
                      pb.StabilizeRequest(model_id="paper-catheter", currents=PRESSED, max_current=0.2,
                                          flow_direction=[1, 0, 0], flow_diameter=0.003, max_flow_speed=0.5,
                                          previous=pb.Equilibrium(theta=[0.0] * 27)),
                      pb.StabilizeRequest(model=small_model, currents=[0.1, 0], flow_direction=[0, 0],
                                          max_current=-1, solver=99)],
        # A stream of messages: open a session, then measurements (one a control step).
        "Track": [[pb.TrackRequest(open=pb.TrackOpen(plan=pb.PlanRequest(model_id="paper-catheter", via_points=via,
                                                                        max_steps=40), delay=1, gain=0.5)),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[-0.017, 0.018, 0.0], step=0)),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(step=1, timestamp=0.048)),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[-0.0171, 0.0181, 0.0]))],
                  [pb.TrackRequest(open=pb.TrackOpen(plan=pb.PlanRequest(model_id="paper-catheter"),
                                                     trajectory="circle", size=0.001, horizon=3, open_loop=True)),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[0.0, 0.0]))],
                  [pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[0.0, 0.0, 0.0]))],
                  # The task-space law settled: the positioning simulated on a held plant,
                  # then approach steps (no image) and positioning steps (an image each).
                  [pb.TrackRequest(open=pb.TrackOpen(
                      plan=pb.PlanRequest(model_id="paper-catheter", via_points=via, max_steps=40), delay=1,
                      task_space=True, hold_force=True, estimate_jacobian=True, along_share=1.0,
                      bias_walk_per_motion=0.1, settle=pb.TrackSettle(plant_id="paper-catheter", iterations=2))),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(step=0)),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[-0.017, 0.018, 0.0])),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[-0.0171, 0.0181, 0.0]))],
                  # Positioned outside the session (its currents), the model-based law's options.
                  [pb.TrackRequest(open=pb.TrackOpen(
                      plan=pb.PlanRequest(model_id="paper-catheter", via_points=via, max_steps=40), open_loop=True,
                      estimate_normal=True, press_margin=2e-3, press_only_before_path=True,
                      settle=pb.TrackSettle(currents=PRESSED))),
                   pb.TrackRequest(measurement=pb.TrackMeasurement(tip=[-0.017, 0.018, 0.0]))]],
    }
    methods = pb.DESCRIPTOR.services_by_name["CatheterPlanner"].methods
    missing = [m.name for m in methods if m.name not in requests]
    if missing:  # every request message the server accepts has its seeds
        raise SystemExit("make_request_seeds: no seed request for %s: add one to `requests`" % ", ".join(missing))
    os.makedirs(OUT, exist_ok=True)
    written = 0
    for index, method in enumerate(methods):
        for k, request in enumerate(requests.get(method.name, [])):
            if method.client_streaming:  # length-led messages
                body = b""
                for message in (request if isinstance(request, list) else [request]):
                    one = message.SerializeToString()
                    assert len(one) < 256
                    body += bytes([len(one)]) + one
            else:
                body = request.SerializeToString()
            for cred, tag in ((1, "query"), (2, "admin"), (0, "none")):
                if cred == 0 and k > 0:
                    continue
                name = "%s-%d-%s" % (method.name.lower(), k, tag)
                with open(os.path.join(OUT, name), "wb") as f:
                    f.write(bytes([index, cred]) + body)
                written += 1
    # A token of the input's own, and a broken message.
    eq = [i for i, m in enumerate(methods) if m.name == "Equilibrium"][0]
    with open(os.path.join(OUT, "equilibrium-own-token"), "wb") as f:
        token = b"not-a-token-0123456789"
        f.write(bytes([eq, 3, len(token)]) + token + requests["Equilibrium"][0].SerializeToString())
    with open(os.path.join(OUT, "equilibrium-truncated"), "wb") as f:
        f.write(bytes([eq, 1]) + requests["Equilibrium"][1].SerializeToString()[:57])
    print("make_request_seeds: %d seeds in %s" % (written + 2, OUT))


if __name__ == "__main__":
    main()
