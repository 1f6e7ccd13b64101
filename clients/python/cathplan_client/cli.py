"""`python3 -m cathplan_client`: the `cathplan` command line, answered by a server.

    python3 -m cathplan_client [--server 127.0.0.1:50051] [--timeout S]
        [--tls-ca CA.pem] [--tls-cert ME.pem --tls-key ME.key] [--tls] [--tls-server-name NAME]
        [--token-file FILE (default: $CATHPLAN_TOKEN)] COMMAND ...
      equilibrium MODEL.json|NAME [--currents=u1,...] [--start THETA.json] [--solver ...]
      jacobian    MODEL.json|NAME [--currents=...] [--start ...] [--solver ...]
      plan        MODEL.json|NAME (--trajectory circle|rectangle|rhomboid|star|figure-eight | --via VIA.csv)
                  [--step 0.002] [--alpha 0.5] [--gamma 1] [--start-currents=...]
                  [--max-current A] [--max-steps N] [--stall-steps 25] [--kkt-backend auto|dense|structured|sparse]
                  [--force-policy floor|band|target|none] [--force-floor N] [--force-band=min,max]
                  [--force-target N] [--force-rate 0.25] [--force-slack 2] [--relaxation 1]
                  [--center=y1,y2] [--size m] [--out PLAN.json]
      track       NOMINAL.json|NAME --plant TRUE.json|NAME (--trajectory ... | --via VIA.csv)
                  [--start-currents=...] [--noise 2e-4] [--delay 1] [--period-steps 1] [--gain 0.8]
                  [--bias-walk 2e-5] [--horizon 0] [--no-delay-compensation] [--no-bias-filter]
                  [--open-loop] [--seed 1] [--max-current A] [--step 0.002] [--center=y1,y2] [--size m]
                  [--out RUN.json]
                  `cathplan track` with the controller on the server (the Track RPC) and the
                  plant simulated here through Equilibrium on TRUE; prints the TrackRun, and
                  the Track round trip's p50/p99 on standard error
      put-model   MODEL.json          prints the model_id
      get-model   MODEL_ID            prints the Model
      health                          prints the server's health status

MODEL is a model file (sent with the request) or, when no such file exists, the id of a
model the server holds (a bundled name such as paper-catheter, a preloaded file's name, or
PutModel's id). The answer goes to standard output as the same JSON as `cathplan` prints
(protobuf's JSON printer, field names as in the .proto, every field present). Exit status:
0 for STATUS_OK, 1 for a result that is not OK, 2 for bad input (INVALID_ARGUMENT,
NOT_FOUND, or a bad file or flag), 3 for any other RPC error (UNAVAILABLE, a deadline).
"""

import argparse
import base64
import json
import math
import os
import sys

import grpc
from google.protobuf import json_format

from cathplan.v1 import cathplan_pb2 as pb

from .client import TOKEN_ENVIRONMENT, Client, PlanCancelled, read_token_file
from .track import open_message, percentile, run_experiment
from .trajectory import (DEFAULT_ALPHA, DEFAULT_CENTER, DEFAULT_FORCE_POLICY, DEFAULT_FORCE_RATE,
                         DEFAULT_FORCE_SLACK, DEFAULT_GAMMA, DEFAULT_MAX_STEPS, DEFAULT_RELAXATION, DEFAULT_SIZE,
                         DEFAULT_STALL_STEPS, DEFAULT_STEP, TRAJECTORIES, read_via_csv, trajectory)

EXIT_OK, EXIT_NOT_OK, EXIT_BAD_INPUT, EXIT_RPC = 0, 1, 2, 3

SOLVERS = {
    "default": pb.SOLVER_UNSPECIFIED,
    "newton": pb.SOLVER_NEWTON,
    "ipopt": pb.SOLVER_IPOPT,
    "ipopt-reduced": pb.SOLVER_IPOPT_REDUCED,
    "ipopt-lbfgs": pb.SOLVER_IPOPT_LBFGS,
    "nlopt": pb.SOLVER_NLOPT,
}


FORCE_POLICIES = {
    "floor": pb.FORCE_POLICY_FLOOR,
    "band": pb.FORCE_POLICY_BAND,
    "target": pb.FORCE_POLICY_TARGET,
    "none": pb.FORCE_POLICY_NONE,
}

KKT_BACKENDS = {
    "auto": pb.KKT_BACKEND_UNSPECIFIED,
    "dense": pb.KKT_BACKEND_DENSE,
    "structured": pb.KKT_BACKEND_STRUCTURED,
    "sparse": pb.KKT_BACKEND_SPARSE,
}


class BadInput(Exception):
    pass


def _double(x):
    # protobuf's C++ printer (SimpleDtoa): 15 significant digits, 17 when 15 do not round-trip.
    if math.isnan(x):
        return '"NaN"'
    if math.isinf(x):
        return '"Infinity"' if x > 0 else '"-Infinity"'
    text = "%.15g" % x
    return text if float(text) == x else "%.17g" % x


def _value(field, value, indent):
    fd = field.__class__
    if field.type == fd.TYPE_MESSAGE:
        return _message(value, indent)
    if field.type in (fd.TYPE_DOUBLE, fd.TYPE_FLOAT):
        return _double(value)
    if field.type == fd.TYPE_BOOL:
        return "true" if value else "false"
    if field.type == fd.TYPE_ENUM:
        named = field.enum_type.values_by_number.get(value)
        return json.dumps(named.name) if named else str(value)
    if field.type in (fd.TYPE_INT64, fd.TYPE_UINT64, fd.TYPE_SINT64, fd.TYPE_FIXED64, fd.TYPE_SFIXED64):
        return '"%d"' % value
    if field.type in (fd.TYPE_STRING,):
        return json.dumps(value, ensure_ascii=False)
    if field.type == fd.TYPE_BYTES:
        return json.dumps(base64.b64encode(value).decode())
    return str(value)


def _message(message, indent):
    items = []
    for field in message.DESCRIPTOR.fields:
        if field.label == field.LABEL_REPEATED:
            values = getattr(message, field.name)
            if not values:
                text = "[]"
            else:
                pad = " " * (indent + 2)
                text = "[\n" + ",\n".join(pad + _value(field, v, indent + 2) for v in values) + \
                       "\n" + " " * (indent + 1) + "]"
        elif (field.message_type is not None or field.containing_oneof is not None) and \
                not message.HasField(field.name):
            continue
        else:
            text = _value(field, getattr(message, field.name), indent + 1)
        items.append(" " * (indent + 1) + json.dumps(field.name) + ": " + text)
    if not items:
        return "{}"
    return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"


def to_json(message):
    """The JSON that `cathplan` prints (proto/json.h: protobuf's JSON printer with field
    names as in the .proto and every field present, json_format.MessageToJson with
    preserving_proto_field_name and including_default_value_fields), laid out as the C++
    printer lays it out, so that the two outputs are equal as text."""
    return _message(message, 0) + "\n"


def numbers(text, flag):
    """A comma-separated list of finite numbers."""
    try:
        values = [float(x) for x in text.split(",")] if text.strip() else []
    except ValueError:
        raise BadInput("%s must be comma-separated numbers, got '%s'" % (flag, text))
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise BadInput("%s[%d] must be a finite number" % (flag, i))
    return values


def read_model(arg):
    """A model file as a Model message, or else the argument as a model id."""
    if not os.path.isfile(arg):
        return arg
    with open(arg) as f:
        text = f.read()
    if not text.strip():
        raise BadInput("%s: the JSON document is empty" % arg)
    try:
        return json_format.Parse(text, pb.Model(), ignore_unknown_fields=False)
    except json_format.ParseError as e:
        raise BadInput("%s: not a valid Model JSON document: %s" % (arg, e))


def read_start(path):
    """--start: an Equilibrium JSON document (its theta) or a bare JSON list of numbers."""
    try:
        with open(path) as f:
            text = f.read()
    except OSError:
        raise BadInput("cannot read file '%s'" % path)
    try:
        return list(json_format.Parse(text, pb.Equilibrium()).theta)
    except json_format.ParseError as e:
        try:
            values = json.loads(text)
        except ValueError:
            values = None
        if not isinstance(values, list) or not all(isinstance(v, (int, float)) for v in values):
            raise BadInput("--start %s: expected an Equilibrium JSON document or a list of numbers (%s)" % (path, e))
        return [float(v) for v in values]


def print_status(status, message):
    if status != pb.STATUS_OK:
        print("cathplan_client: %s: %s" % (pb.Status.Name(status), message), file=sys.stderr)
    return EXIT_OK if status == pb.STATUS_OK else EXIT_NOT_OK


def run_equilibrium(client, args, jacobian):
    model = read_model(args.model)
    currents = numbers(args.currents, "--currents") if args.currents is not None else []
    start = read_start(args.start) if args.start else []
    call = client.jacobian if jacobian else client.equilibrium
    answer = call(model, currents=currents, start_theta=start, solver=SOLVERS[args.solver])
    print(to_json(answer))
    eq = answer.equilibrium if jacobian else answer
    return print_status(eq.status, eq.message)


def read_via(args, command):
    """The via points of --via (a list of (y1, y2) in metres), or None when --trajectory
    names the path instead; BadInput (naming `command`) with neither."""
    if args.via:
        try:
            return read_via_csv(args.via)
        except OSError:
            raise BadInput("cannot read file '%s'" % args.via)
        except ValueError as e:
            raise BadInput(str(e))
    if args.trajectory:
        return None
    raise BadInput("%s: give --trajectory %s or --via FILE.csv" % (command, "|".join(TRAJECTORIES)))


def fit_groups(args):
    """--fit's comma-separated parameter groups (calibrate, design-experiment)."""
    return [g for g in args.fit.split(",") if g]


def run_plan(client, args):
    model = read_model(args.model)
    via = read_via(args, "plan")
    if via is None:
        center = numbers(args.center, "--center") if args.center is not None else list(DEFAULT_CENTER)
        if len(center) != 2:
            raise BadInput("--center must have 2 numbers (y1,y2 in metres)")
        if not (args.size > 0 and math.isfinite(args.size)):
            raise BadInput("--size must be a number > 0 (m)")
        via = trajectory(args.trajectory, center, args.size, 2.0 * args.step)
    policy = args.force_policy
    band = []
    if args.force_band is not None:
        band = numbers(args.force_band, "--force-band")
        if len(band) != 2:
            raise BadInput("--force-band must have 2 numbers (min,max in newtons)")
        policy = policy or "band"
    if args.force_target is not None:
        policy = policy or "target"
    policy = policy or DEFAULT_FORCE_POLICY
    if policy == "band" and not band:
        raise BadInput("--force-policy band needs --force-band=min,max (N)")
    if policy == "target" and args.force_target is None:
        raise BadInput("--force-policy target needs --force-target N")
    request = pb.PlanRequest(
        start_currents=numbers(args.start_currents, "--start-currents") if args.start_currents else [],
        via_points=[pb.Point2(y1=y1, y2=y2) for y1, y2 in via],
        step=args.step, alpha=args.alpha, gamma=args.gamma, max_steps=args.max_steps,
        max_current=args.max_current, stall_steps=args.stall_steps,
        kkt_backend=KKT_BACKENDS[args.kkt_backend], force_policy=FORCE_POLICIES[policy],
        force_floor=args.force_floor, force_target=args.force_target or 0.0,
        force_rate=args.force_rate, force_slack=args.force_slack, relaxation=args.relaxation)
    if band:
        request.force_min, request.force_max = band
    if isinstance(model, str):
        request.model_id = model
    else:
        request.model.CopyFrom(model)
    tty = sys.stderr.isatty()

    def progress(p):
        if tty:
            sys.stderr.write("\rcathplan_client plan: step %d, via point %d/%d" % (p.step, p.via_index + 1, p.via_count))
        return True

    plan = client.plan(request, on_progress=progress)
    if tty:
        sys.stderr.write("\r\033[K")
    text = to_json(plan)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    else:
        print(text)
    print("cathplan_client plan: %s, %d steps, rms error %.3f mm, max error %.3f mm"
          % (pb.Status.Name(plan.status), len(plan.steps), 1e3 * plan.rms_error, 1e3 * plan.max_error),
          file=sys.stderr)
    print("cathplan_client plan: force policy %s" % plan.force_policy, file=sys.stderr)
    return print_status(plan.status, plan.message)


def read_observations(path):
    """OBS.csv as (currents, tip[, sigma]) tuples; the number of currents is checked by the server."""
    try:
        lines = [l.strip() for l in open(path) if l.strip() and not l.startswith("#")]
    except OSError:
        raise BadInput("--observations %s: cannot read the file" % path)
    if len(lines) < 2:
        raise BadInput("--observations %s: expected a header line, then one observation a line" % path)
    width = len(lines[0].split(","))
    has_sigma = lines[0].split(",")[-1].strip() == "sigma"
    obs = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            v = [float(x) for x in line.split(",")]
        except ValueError:
            raise BadInput("--observations %s:%d: not a list of numbers" % (path, i))
        if len(v) != width or len(v) < 4:
            raise BadInput("--observations %s:%d: %d numbers, the header has %d" % (path, i, len(v), width))
        if has_sigma:
            obs.append((v[:-4], v[-4:-1], v[-1]))
        else:
            obs.append((v[:-3], v[-3:]))
    return obs


def run_track(client, args):
    nominal, truth = read_model(args.model), read_model(args.plant)
    via = read_via(args, "track")
    trajectory_name = args.trajectory if via is None else None
    center = numbers(args.center, "--center") if args.center is not None else None
    if center is not None and len(center) != 2:
        raise BadInput("--center must have 2 numbers (y1,y2 in metres)")
    if not (args.noise >= 0 and math.isfinite(args.noise)):
        raise BadInput("--noise must be a finite number >= 0 (m)")
    if args.period_steps < 1:
        raise BadInput("--period-steps must be >= 1")
    if args.delay < 0:
        raise BadInput("--delay must be a whole number of steps >= 0")
    if args.settle_iterations < 0:
        raise BadInput("--settle-iterations must be >= 0")
    if args.settle_on_measurements:
        raise BadInput("--settle (on measurements) is not served yet: --settle-oracle runs the settle on the plant's "
                       "own plan, on the server")
    if args.settle and not args.task_space and not args.open_loop:
        raise BadInput("--settle-oracle needs --task-space or --open-loop")
    force_band = None
    if args.force_band is not None:
        force_band = numbers(args.force_band, "--force-band")
        if len(force_band) != 2:
            raise BadInput("--force-band must have 2 numbers (min,max in N)")
    message = open_message(
        nominal, via=via, trajectory=trajectory_name, center=center, size=args.size, step=args.step,
        start_currents=numbers(args.start_currents, "--start-currents") if args.start_currents else [],
        max_current=args.max_current, gain=args.gain, delay=args.delay,
        compensate_delay=not args.no_delay_compensation, noise=args.noise, bias_walk=args.bias_walk,
        bias_filter=not args.no_bias_filter, open_loop=args.open_loop, horizon=args.horizon,
        task_space=args.task_space, hold_force=args.hold_force, estimate_jacobian=args.estimate_jacobian,
        estimate_normal=args.estimate_normal, press_margin=args.press_margin,
        press_only_before_path=args.press_only_before_path, bias_walk_per_motion=args.bias_walk_per_motion,
        along_share=args.along_share, keep_model_contact=args.keep_model_contact, force_floor=args.force_floor,
        force_band=force_band, settle_plant=truth if args.settle else None, settle_iterations=args.settle_iterations)
    run, timings = run_experiment(client, message, truth, noise=args.noise, seed=args.seed,
                                  period_steps=args.period_steps)
    text = to_json(run)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    else:
        print(text)
    t = timings["track"]
    print("cathplan_client track: %s (%s), %d steps, true rms error %.3f mm, max %.3f mm; Track round trip "
          "p50 %.0f us, p99 %.0f us; plant step p50 %.0f us"
          % (pb.Status.Name(run.status), "open loop" if args.open_loop else "closed loop", len(run.steps),
             1e3 * run.rms_error, 1e3 * run.max_error, 1e6 * percentile(t, 50), 1e6 * percentile(t, 99),
             1e6 * percentile(timings["plant"], 50)), file=sys.stderr)
    return print_status(run.status, run.message)


def run_calibrate(client, args):
    model = read_model(args.model)
    r = client.calibrate(model, read_observations(args.observations), fit=fit_groups(args), noise=args.noise,
                         loss=args.loss)
    if r.status != pb.STATUS_OK:
        return print_status(r.status, r.message)
    if args.out:
        with open(args.out, "w") as f:
            f.write(to_json(r.model) + "\n")
    if args.report:
        with open(args.report, "w") as f:
            f.write(to_json(r.report) + "\n")
    elif not args.out:
        print(to_json(r.report))
    print("cathplan_client calibrate: " + r.message, file=sys.stderr)
    return EXIT_OK


def run_design(client, args):
    model = read_model(args.model)
    r = client.design_experiment(model, args.count, fit=fit_groups(args), max_current=args.max_current,
                                 seed=args.seed, noise=args.noise, candidates=args.candidates)
    if r.status != pb.STATUS_OK:
        return print_status(r.status, r.message)
    width = len(r.currents[0].values) if r.currents else 0
    lines = [",".join("u%d" % (i + 1) for i in range(width))]
    lines += [",".join(repr(v) for v in u.values) for u in r.currents]
    text = "\n".join(lines) + "\n"
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    contacts = sum(1 for c in r.in_contact if c)
    print("cathplan_client design-experiment: %s; %d in contact, %d in free space"
          % (r.message, contacts, len(r.currents) - contacts), file=sys.stderr)
    for p in r.parameters:
        if p.identifiable:
            print("  %-24s %.4g %s" % (p.name, p.expected_standard_error, p.unit), file=sys.stderr)
        else:
            print("  %-24s not identifiable" % p.name, file=sys.stderr)
    return EXIT_OK


def run_stabilize(client, args):
    model = read_model(args.model)
    currents = numbers(args.currents, "--currents") if args.currents is not None else []
    previous = None
    if args.previous:
        try:
            with open(args.previous) as f:
                previous = json_format.Parse(f.read(), pb.Equilibrium())
        except OSError:
            raise BadInput("cannot read file '%s'" % args.previous)
        except json_format.ParseError as e:
            raise BadInput("--previous %s: not an Equilibrium JSON document (%s)" % (args.previous, e))
    direction = numbers(args.flow_direction, "--flow-direction") if args.flow_direction is not None else []
    if direction and len(direction) != 3:
        raise BadInput("--flow-direction must have 3 numbers (x,y,z)")
    if not (args.max_current >= 0 and math.isfinite(args.max_current)):
        raise BadInput("--max-current must be >= 0")
    r = client.stabilize(model, currents=currents, previous=previous, max_current=args.max_current,
                         flow_direction=direction, flow_diameter=args.flow_diameter,
                         max_flow_speed=args.max_flow_speed, max_iterations=args.max_iterations,
                         solver=SOLVERS[args.solver])
    text = to_json(r)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    print("cathplan_client stabilize: %s" % r.message, file=sys.stderr)
    return print_status(r.status, r.message)


def parser():
    p = argparse.ArgumentParser(prog="python3 -m cathplan_client",
                                description="cathplan's command line, answered by a cathplan server")
    p.add_argument("--server", default="127.0.0.1:50051", help="host:port of the server")
    p.add_argument("--timeout", type=float, default=None, help="deadline of the call (s)")
    p.add_argument("--tls-ca", help="TLS: PEM CA certificate(s) that signed the server's certificate")
    p.add_argument("--tls-cert", help="mutual TLS: this client's PEM certificate")
    p.add_argument("--tls-key", help="mutual TLS: this client's PEM private key")
    p.add_argument("--tls", action="store_true", help="TLS, the server's certificate checked against the system's CAs")
    p.add_argument("--tls-server-name", help="the name the server's certificate must carry, when not the host of --server")
    p.add_argument("--token-file", help="a file holding this client's token alone (default: $%s)" % TOKEN_ENVIRONMENT)
    sub = p.add_subparsers(dest="command", required=True)
    for name, what in (("equilibrium", "quasistatic equilibrium of eq. (3)"),
                       ("jacobian", "the Jacobians at the equilibrium")):
        e = sub.add_parser(name, help=what)
        e.add_argument("model", help="model file (JSON) or a model id the server holds (paper-catheter)")
        e.add_argument("--currents", help="coil currents u (A), comma-separated, 3 per actuator")
        e.add_argument("--start", help="starting theta: an Equilibrium JSON file or a JSON list")
        e.add_argument("--solver", default="default", choices=sorted(SOLVERS))
    pl = sub.add_parser("plan", help="Algorithm 1: currents that steer the tip along a path on the surface")
    pl.add_argument("model")
    group = pl.add_mutually_exclusive_group()
    group.add_argument("--trajectory", choices=list(TRAJECTORIES))
    group.add_argument("--via", help="CSV of via points, one 'y1,y2' (m) a line")
    pl.add_argument("--step", type=float, default=DEFAULT_STEP, help="sigma (m)")
    pl.add_argument("--alpha", type=float, default=DEFAULT_ALPHA)
    pl.add_argument("--gamma", type=float, default=DEFAULT_GAMMA)
    pl.add_argument("--start-currents", help="currents at the start (A)")
    pl.add_argument("--max-current", type=float, default=0.0)
    pl.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS)
    pl.add_argument("--stall-steps", type=int, default=DEFAULT_STALL_STEPS,
                    help="steps without progress before a via point is out of reach")
    pl.add_argument("--kkt-backend", default="auto", choices=list(KKT_BACKENDS))
    pl.add_argument("--force-policy", choices=list(FORCE_POLICIES), default=None,
                    help="contact force policy (default %s)" % DEFAULT_FORCE_POLICY)
    pl.add_argument("--force-floor", type=float, default=0.0, help="floor: the force kept above this (N)")
    pl.add_argument("--force-band", help="band: min,max contact force (N); implies --force-policy band")
    pl.add_argument("--force-target", type=float, help="target: contact force (N); implies --force-policy target")
    pl.add_argument("--force-rate", type=float, default=DEFAULT_FORCE_RATE,
                    help="largest force correction a step, in k_n |dy|")
    pl.add_argument("--force-slack", type=float, default=DEFAULT_FORCE_SLACK,
                    help="floor: eq. (12) free within this factor of the start force")
    pl.add_argument("--relaxation", type=float, default=DEFAULT_RELAXATION,
                    help="laps: share of a revisit's drift taken back per catheter length; 0: none")
    pl.add_argument("--center", help="trajectory centre y1,y2 (m)")
    pl.add_argument("--size", type=float, default=DEFAULT_SIZE, help="circle radius / polygon half-width (m)")
    pl.add_argument("--out", help="write the Plan JSON here instead of standard output")
    cal = sub.add_parser("calibrate", help="fit model parameters to observed tips (calibration.md)")
    cal.add_argument("model")
    cal.add_argument("--observations", required=True, help="OBS.csv: a header, then u1..u3m,x,y,z[,sigma] a line")
    cal.add_argument("--fit", default="", help="groups: rest,rest-curvature,surface,stiffness,moment,field,base")
    cal.add_argument("--noise", type=float, default=0.0, help="default sigma (m); 0: the server's 1e-4")
    cal.add_argument("--loss", default="", choices=["", "huber", "cauchy", "none"])
    cal.add_argument("--out", help="write the fitted model (JSON) here")
    cal.add_argument("--report", help="write the CalibrationReport (JSON) here (default: standard output)")
    de = sub.add_parser("design-experiment", help="D-optimal currents for a calibration (calibration.md)")
    de.add_argument("model")
    de.add_argument("--fit", default="", help="groups, as for calibrate")
    de.add_argument("--count", type=int, required=True, help="how many current vectors")
    de.add_argument("--max-current", type=float, default=0.0, help="bound on every coil's current (A); 0: from the model")
    de.add_argument("--noise", type=float, default=1e-4, help="sigma of a measurement (m), for the expected standard errors")
    de.add_argument("--seed", type=int, default=1, help="random candidates' seed")
    de.add_argument("--candidates", type=int, default=300, help="random candidate currents")
    de.add_argument("--out", help="write the plan (CSV: u1..u3m a line) here instead of standard output")
    tr = sub.add_parser("track", help="closed loop on a simulated catheter through the Track RPC (calibration.md)")
    tr.add_argument("model", help="the controller's model: a file (sent inline) or a model id")
    tr.add_argument("--plant", required=True, help="the simulated true catheter: a file or a model id")
    group = tr.add_mutually_exclusive_group()
    group.add_argument("--trajectory", choices=list(TRAJECTORIES))
    group.add_argument("--via", help="CSV of via points in the NOMINAL chart, one 'y1,y2' (m) a line")
    tr.add_argument("--center", help="trajectory centre y1,y2 (m)")
    tr.add_argument("--size", type=float, default=0.0, help="circle radius / polygon half-width (m); 0: the default")
    tr.add_argument("--step", type=float, default=DEFAULT_STEP, help="the plan's sigma (m)")
    tr.add_argument("--start-currents", help="currents at the start (A)")
    tr.add_argument("--noise", type=float, default=2e-4, help="measurement noise per axis (m)")
    tr.add_argument("--delay", type=int, default=1, help="measurement delay (control steps)")
    tr.add_argument("--period-steps", type=int, default=1, help="a measurement every this many control steps")
    tr.add_argument("--gain", type=float, default=None, help="feedback gain in [0, 1.5] (default: the server's 0.8)")
    tr.add_argument("--bias-walk", type=float, default=None, help="the bias filter's random walk per step (m)")
    tr.add_argument("--horizon", type=int, default=0, help="receding horizon of N steps (0: the one-step law)")
    tr.add_argument("--no-delay-compensation", action="store_true")
    tr.add_argument("--no-bias-filter", action="store_true")
    tr.add_argument("--open-loop", action="store_true", help="replay the nominal plan's currents")
    tr.add_argument("--task-space", action="store_true",
                    help="feedback on the measured tip with the plan's Jacobians; the model is never re-solved")
    tr.add_argument("--hold-force", action="store_true", help="with --task-space: hold the model's force at the start's")
    tr.add_argument("--estimate-jacobian", action="store_true", help="adapt a 2x2 correction of the task Jacobian")
    tr.add_argument("--estimate-normal", action="store_true", help="estimate the true surface's offset and tilt")
    tr.add_argument("--press-margin", type=float, default=0.0,
                    help="hold the estimated contact force above k_n times this depth (m); 0: off")
    tr.add_argument("--press-only-before-path", action="store_true",
                    help="no path correction before the plan reaches via point 0")
    tr.add_argument("--bias-walk-per-motion", type=float, default=None,
                    help="the bias walk's share of each step's nominal motion (default: the server's 0.3)")
    tr.add_argument("--along-share", type=float, default=None,
                    help="the share of the error along the path fed back, in [0, 1] (default: the server's 0.3)")
    tr.add_argument("--keep-model-contact", action="store_true",
                    help="halve a correction that lifts the controller's model off its surface (experimental)")
    tr.add_argument("--force-floor", type=float, default=0.0, help="the nominal plan's contact force floor (N)")
    tr.add_argument("--force-band", help="the nominal plan's contact force band min,max (N)")
    tr.add_argument("--settle-oracle", dest="settle", action="store_true",
                    help="bring the plant onto its surface at via point 0 first (the positioning simulated on the "
                         "server by Algorithm 1 on the plant's model, as `cathplan track --settle-oracle`), then track")
    tr.add_argument("--settle", dest="settle_on_measurements", action="store_true",
                    help="`cathplan track --settle` (the settle on measurements): not served yet")
    tr.add_argument("--settle-iterations", type=int, default=0, help="positioning steps at via point 0 after the settle")
    tr.add_argument("--seed", type=int, default=1, help="the noise's seed")
    tr.add_argument("--max-current", type=float, default=0.0, help="bound on every coil's current (A); 0: none")
    tr.add_argument("--out", help="write the TrackRun JSON here instead of standard output")
    st = sub.add_parser("stabilize", help="currents that hold the tip with the smallest contact ratio |f_t|/f_n")
    st.add_argument("model")
    st.add_argument("--currents", help="start currents (A), comma-separated, 3 per actuator")
    st.add_argument("--previous", help="an Equilibrium JSON answer whose contact state this continues")
    st.add_argument("--max-current", type=float, default=0.0, help="|u_i| <= this (A); 0: unbounded")
    st.add_argument("--max-iterations", type=int, default=30)
    st.add_argument("--solver", default="default", choices=sorted(SOLVERS))
    st.add_argument("--flow-direction", help="x,y,z: also the largest flow speed along it the contact survives")
    st.add_argument("--flow-diameter", type=float, default=0.0, help="the drag's diameter (m); 0: the model's")
    st.add_argument("--max-flow-speed", type=float, default=5.0, help="the flow search's ceiling (m/s)")
    st.add_argument("--out", help="write the StabilizeResponse JSON here instead of standard output")
    put = sub.add_parser("put-model", help="store a model on the server; prints its model_id")
    put.add_argument("model")
    get = sub.add_parser("get-model", help="print a model the server holds")
    get.add_argument("model_id")
    sub.add_parser("health", help="the server's health (grpc.health.v1)")
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    try:
        try:
            token = read_token_file(args.token_file) if args.token_file else os.environ.get(TOKEN_ENVIRONMENT)
        except OSError:
            raise BadInput("--token-file %s: cannot read the file" % args.token_file)
        except ValueError as e:
            raise BadInput("--token-file " + str(e))
        for flag, path in (("--tls-ca", args.tls_ca), ("--tls-cert", args.tls_cert), ("--tls-key", args.tls_key)):
            if path and not os.path.isfile(path):
                raise BadInput("%s %s: cannot read the file" % (flag, path))
        if bool(args.tls_cert) != bool(args.tls_key):
            raise BadInput("--tls-cert and --tls-key go together (mutual TLS)")
        with Client(args.server, timeout=args.timeout, tls_ca=args.tls_ca, tls_cert=args.tls_cert,
                    tls_key=args.tls_key, tls=args.tls, tls_server_name=args.tls_server_name,
                    token=token or None) as client:
            if args.command in ("equilibrium", "jacobian"):
                return run_equilibrium(client, args, args.command == "jacobian")
            if args.command == "plan":
                return run_plan(client, args)
            if args.command == "track":
                return run_track(client, args)
            if args.command == "calibrate":
                return run_calibrate(client, args)
            if args.command == "design-experiment":
                if args.count < 1:
                    raise BadInput("--count must be >= 1")
                if args.seed < 0:
                    raise BadInput("--seed must be >= 0")
                return run_design(client, args)
            if args.command == "stabilize":
                if args.max_iterations < 0:
                    raise BadInput("--max-iterations must be >= 0")
                return run_stabilize(client, args)
            if args.command == "put-model":
                model = read_model(args.model)
                if isinstance(model, str):
                    raise BadInput("cannot read model file '%s'" % args.model)
                print(client.put_model(model))
                return EXIT_OK
            if args.command == "get-model":
                print(to_json(client.get_model(args.model_id)))
                return EXIT_OK
            if args.command == "health":
                status = client.health()
                print(status)
                return EXIT_OK if status == "SERVING" else EXIT_NOT_OK
    except BadInput as e:
        print("cathplan_client: %s" % e, file=sys.stderr)
        return EXIT_BAD_INPUT
    except PlanCancelled as e:
        print("cathplan_client: %s" % e, file=sys.stderr)
        return EXIT_RPC
    except grpc.RpcError as e:
        print("cathplan_client: %s: %s" % (e.code().name, e.details()), file=sys.stderr)
        if e.code() in (grpc.StatusCode.INVALID_ARGUMENT, grpc.StatusCode.NOT_FOUND):
            return EXIT_BAD_INPUT
        return EXIT_RPC
    return EXIT_BAD_INPUT
