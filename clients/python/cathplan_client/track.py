"""The closed loop served (the `Track` RPC, calibration.md § cathplan track): a session
object for a localiser that closes the loop itself, and the whole simulated experiment of
`cathplan track` run from the client.

    from cathplan_client import Client
    from cathplan_client.track import TrackSession
    with Client("127.0.0.1:50051") as c:
        session = TrackSession(c, pb.TrackOpen(plan=pb.PlanRequest(model_id="paper-catheter"),
                                               trajectory="circle"))
        while not session.done:
            command = session.step(localise())     # the measured tip (m), or None
            send_to_coils(command.currents)
        session.close()

run_experiment() is `cathplan track NOMINAL --plant TRUE` with the controller on the server
and the plant here: the true catheter is simulated by the server's Equilibrium RPC on the
TRUE model (each step continuing the previous answer's contact state, `previous`, so that
friction acts as in a sequence), the noise and the delay added here with the same
generator as the command line's (PortableNormal: the same draws for the same seed), and
the errors read in the nominal chart that the session reports. The controller never sees
the TRUE model.
"""

import math
import queue
import time

import grpc

from cathplan.v1 import cathplan_pb2 as pb

_MASK = (1 << 64) - 1


class PortableNormal:
    """tracking/track.h PortableNormal: splitmix64 and Box-Muller, draw for draw."""

    def __init__(self, seed):
        self.state = seed & _MASK

    def _bits(self):
        self.state = (self.state + 0x9E3779B97F4A7C15) & _MASK
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
        return z ^ (z >> 31)

    def next(self):
        u1 = float((self._bits() >> 11) + 1) * 2.0 ** -53
        u2 = float(self._bits() >> 11) * 2.0 ** -53
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)

    def next3(self, sigma):
        a = self.next()
        b = self.next()
        c = self.next()
        return [sigma * a, sigma * b, sigma * c]


def distance_to_polyline(via, y):
    """planner/planner.h DistanceToPolyline, operation for operation."""
    if len(via) == 1:
        dx, dy = y[0] - via[0][0], y[1] - via[0][1]
        return math.sqrt(dx * dx + dy * dy)
    best = math.inf
    for (a0, a1), (b0, b1) in zip(via, via[1:]):
        d0, d1 = b0 - a0, b1 - a1
        len2 = d0 * d0 + d1 * d1
        t = min(max(((y[0] - a0) * d0 + (y[1] - a1) * d1) / len2, 0.0), 1.0) if len2 > 0.0 else 0.0
        p0, p1 = y[0] - (a0 + t * d0), y[1] - (a1 + t * d1)
        best = min(best, math.sqrt(p0 * p0 + p1 * p1))
    return best


class Chart:
    """The nominal chart of a session (TrackStarted): y = [e1, e2]^T (x - o)."""

    def __init__(self, started):
        self.o = list(started.chart_origin)
        self.e1 = list(started.chart_e1)
        self.e2 = list(started.chart_e2)

    def coordinates(self, x):
        d = [x[0] - self.o[0], x[1] - self.o[1], x[2] - self.o[2]]
        return ((self.e1[0] * d[0] + self.e1[1] * d[1]) + self.e1[2] * d[2],
                (self.e2[0] * d[0] + self.e2[1] * d[1]) + self.e2[2] * d[2])


class TrackError(Exception):
    """The stream ended before the session did (the server's status is in .code, .details)."""

    def __init__(self, error):
        super().__init__("%s: %s" % (error.code().name, error.details()))
        self.code = error.code()
        self.details = error.details()


class TrackSession:
    """One Track stream: opened by the constructor (raises grpc.RpcError for bad input),
    then step() once a control step. `started` is the TrackStarted; when its status is not
    STATUS_OK the plan failed and the session is over (done)."""

    _END = object()

    def __init__(self, client, open_message, timeout=None):
        self._requests = queue.Queue()
        self._requests.put(pb.TrackRequest(open=open_message))
        self._replies = client.stub.Track(self._request_iterator(), timeout=client._timeout(timeout),
                                          metadata=client.metadata)
        self.steps = 0
        self.done = False
        reply = self._read()
        if reply.WhichOneof("reply") != "started":
            self.cancel()
            raise RuntimeError("the Track stream answered open with a command")
        self.started = reply.started
        # What the next measurement is for (a settled session's settle first): TrackPhase.
        self.next_phase = self.started.phase
        if self.started.status != pb.STATUS_OK:
            self.close()

    def _request_iterator(self):
        while True:
            item = self._requests.get()
            if item is self._END:
                return
            yield item

    def _read(self):
        try:
            return next(self._replies)
        except StopIteration:
            self._end()
            raise RuntimeError("the Track stream ended without an answer")
        except grpc.RpcError:
            self._end()
            raise

    def _end(self):
        # The stream is over: the request iterator (on gRPC's thread) ends too.
        if not self.done:
            self.done = True
            self._requests.put(self._END)

    def step(self, tip, timestamp=0.0):
        """Sends the measured tip (3 numbers, m; None: no measurement this step) and returns
        the TrackCommand: the currents to send and what the controller believes."""
        if self.done:
            raise RuntimeError("the Track session is over")
        m = pb.TrackMeasurement(tip=list(tip) if tip is not None else [], step=self.steps, timestamp=timestamp)
        self._requests.put(pb.TrackRequest(measurement=m))
        command = self._read().command
        self.steps = command.step  # the next measurement's step
        self.next_phase = command.next_phase
        if command.done:
            self.close()
        return command

    def close(self):
        """Half-closes the stream (ends the session when it is still open) and waits for
        the server's status; raises grpc.RpcError when it is not OK."""
        self._end()
        for _ in self._replies:
            pass

    def cancel(self):
        """Cancels the call: the server ends the session and frees its state."""
        self._replies.cancel()
        self._end()


def open_message(nominal, via=None, trajectory=None, center=None, size=0.0, step=0.0, start_currents=(),
                 max_current=0.0, gain=None, delay=1, compensate_delay=True, noise=None, bias_walk=None,
                 bias_filter=True, open_loop=False, horizon=0, task_space=False, hold_force=False,
                 estimate_jacobian=False, estimate_normal=False, press_margin=0.0, press_only_before_path=False,
                 bias_walk_per_motion=None, along_share=None, keep_model_contact=False, force_floor=0.0,
                 force_band=None, settle_plant=None, settle_currents=None, settle_iterations=0):
    """The TrackOpen of `cathplan track`'s flags (nominal: a Model or a model id).
    settle_plant (a Model or a model id): `--settle-oracle`, the positioning to via point 0
    simulated on that model; settle_currents instead: the plant is positioned already."""
    plan = pb.PlanRequest(start_currents=list(start_currents), step=step, max_current=max_current,
                          force_floor=force_floor)
    if force_band is not None:
        plan.force_policy = pb.FORCE_POLICY_BAND
        plan.force_min, plan.force_max = force_band
    if isinstance(nominal, str):
        plan.model_id = nominal
    else:
        plan.model.CopyFrom(nominal)
    if via is not None:
        plan.via_points.extend(pb.Point2(y1=y1, y2=y2) for y1, y2 in via)
    m = pb.TrackOpen(plan=plan, trajectory=trajectory or "", size=size, delay=delay,
                     no_delay_compensation=not compensate_delay, no_bias_filter=not bias_filter,
                     open_loop=open_loop, horizon=horizon, task_space=task_space, hold_force=hold_force,
                     estimate_jacobian=estimate_jacobian, estimate_normal=estimate_normal,
                     press_margin=press_margin, press_only_before_path=press_only_before_path,
                     keep_model_contact=keep_model_contact)
    if center is not None:
        m.center.CopyFrom(pb.Point2(y1=center[0], y2=center[1]))
    if gain is not None:
        m.gain = gain
    if noise is not None:
        m.measurement_noise = noise
    if bias_walk is not None:
        m.bias_walk = bias_walk
    if bias_walk_per_motion is not None:
        m.bias_walk_per_motion = bias_walk_per_motion
    if along_share is not None:
        m.along_share = along_share
    if settle_plant is not None or settle_currents is not None:
        m.settle.iterations = settle_iterations
        if settle_currents is not None:
            m.settle.currents.extend(settle_currents)
        elif isinstance(settle_plant, str):
            m.settle.plant_id = settle_plant
        else:
            m.settle.plant.CopyFrom(settle_plant)
    return m


def _mm(y):
    return "(%.3f, %.3f) mm" % (1e3 * y[0], 1e3 * y[1])


def run_experiment(client, open_msg, truth, noise=2e-4, seed=1, period_steps=1, snap_steps=4.0, on_step=None):
    """`cathplan track`'s experiment (tracking/track.cc RunTrack) with the controller served:
    the plant (`truth`: a Model or a model id) stepped by the server's Equilibrium RPC,
    measurements with Gaussian noise `noise` (m per axis) from open_msg.delay steps
    before, one every `period_steps` steps. Returns (TrackRun, timings): the run as the
    command line writes it, and the seconds of every Track round trip and plant step."""
    t0 = time.perf_counter()
    run = pb.TrackRun()
    timings = {"track": [], "plant": [], "plan": 0.0}

    def finish(status, message, first_path_step=-1):
        run.status = status
        run.message = message
        run.first_path_step = first_path_step
        if first_path_step >= 0:
            errors = [s.error for s in run.steps[first_path_step:]]
            sum2 = 0.0
            for e in errors:
                sum2 += e * e
            run.rms_error = math.sqrt(sum2 / len(errors)) if errors else 0.0
            run.max_error = max(errors) if errors else 0.0
        run.solve_seconds = time.perf_counter() - t0
        return run, timings

    tp = time.perf_counter()
    session = TrackSession(client, open_msg)
    timings["plan"] = time.perf_counter() - tp
    st = session.started
    if st.status != pb.STATUS_OK:
        return finish(st.status, st.message)
    chart = Chart(st)
    via = [(p.y1, p.y2) for p in st.via_points]
    delay = open_msg.delay
    sigma = st.sigma
    eq = client.equilibrium(truth, currents=list(st.start_currents))
    if eq.status != pb.STATUS_OK:
        session.cancel()
        return finish(pb.STATUS_NOT_CONVERGED, "the start: the plant's equilibrium: %s (%s)"
                      % (pb.Status.Name(eq.status), eq.message))
    normal = PortableNormal(seed)
    true_tips = []

    def record(currents, desired, via_index):
        s = run.steps.add()
        s.currents.extend(currents)
        s.true_tip.extend(eq.tip)
        y = chart.coordinates(eq.tip)
        s.true_surface.y1, s.true_surface.y2 = y
        s.desired.y1, s.desired.y2 = desired
        s.error = distance_to_polyline(via, y)
        s.in_contact = eq.in_contact
        s.contact_force = eq.contact_force
        s.via_index = max(0, via_index)
        true_tips.append(list(eq.tip))
        return s

    record(st.start_currents, (st.start_desired.y1, st.start_desired.y2), -1)
    first = st.first_path_step
    base = st.settle_steps  # the settle's steps (RunTrack's): then the path from here
    phase = st.phase
    while st.num_steps and not session.done:
        k = len(run.steps) - 1  # the step whose measurement is sent
        if phase != pb.TRACK_PHASE_RUN:
            run.steps[k].measured_tip.extend([0.0, 0.0, 0.0])  # RunTrack records no image in the settle
        if phase == pb.TRACK_PHASE_SETTLE_APPROACH:
            tip = None  # the positioning's currents need no image
        elif phase == pb.TRACK_PHASE_SETTLE_POSITIONING:
            noise3 = normal.next3(noise)  # a fresh image: the tip now
            tip = [eq.tip[0] + noise3[0], eq.tip[1] + noise3[1], eq.tip[2] + noise3[2]]
        else:
            noise3 = normal.next3(noise)
            seen = true_tips[max(base, k - delay)]
            measured = [seen[0] + noise3[0], seen[1] + noise3[1], seen[2] + noise3[2]]
            run.steps[k].measured_tip.extend(measured)
            tip = measured if (k - base) % period_steps == 0 else None
        tc = time.perf_counter()
        command = session.step(tip, timestamp=tc - t0)
        timings["track"].append(time.perf_counter() - tc)
        if command.status != pb.STATUS_OK:
            return finish(pb.STATUS_NOT_CONVERGED, "step %d: %s" % (k + 1, command.message), first)
        phase = session.next_phase
        ts = time.perf_counter()
        eq_next = client.equilibrium(truth, currents=list(command.currents), previous=eq)
        timings["plant"].append(time.perf_counter() - ts)
        if eq_next.status != pb.STATUS_OK:
            session.cancel()
            return finish(pb.STATUS_NOT_CONVERGED, "step %d: the plant's equilibrium: %s (%s)"
                          % (k + 1, pb.Status.Name(eq_next.status), eq_next.message), first)
        before = (run.steps[-1].true_surface.y1, run.steps[-1].true_surface.y2)
        eq = eq_next
        now = record(command.currents, (command.desired.y1, command.desired.y2),
                     command.via_index if command.on_path else -1)
        if on_step is not None:
            on_step(k + 1, command, now)
        y = (now.true_surface.y1, now.true_surface.y2)
        if command.phase != pb.TRACK_PHASE_RUN:
            # RunTrack's settle: the plant must be on its surface where each of its parts ends.
            if phase != command.phase and not eq.in_contact:
                session.cancel()
                if command.phase == pb.TRACK_PHASE_SETTLE_APPROACH:
                    text = "the settle ended with the plant's tip off its surface, at %s"
                else:
                    text = "the settle's positioning lifted the plant's tip off its surface, at %s"
                return finish(pb.STATUS_UNREACHABLE, text % _mm(y), first)
            continue
        where = "step %d (heading for via point %d, desired %s)" % (k + 1, command.via_index,
                                                                   _mm((command.desired.y1, command.desired.y2)))
        if command.on_path and not eq.in_contact:
            session.cancel()
            return finish(pb.STATUS_UNREACHABLE, "the plant's tip left the surface at %s: the true tip is at %s"
                          % (where, _mm(y)), first)
        jump = math.hypot(y[0] - before[0], y[1] - before[1])
        if jump > snap_steps * sigma:
            session.cancel()
            return finish(pb.STATUS_UNREACHABLE, "the plant snapped at %s: the true tip jumped %f mm in one step, to %s"
                          % (where, 1e3 * jump, _mm(y)), first)
    if not session.done:
        session.close()
    noise3 = normal.next3(noise)
    seen = true_tips[max(base, len(run.steps) - 1 - delay)]
    run.steps[-1].measured_tip.extend([seen[0] + noise3[0], seen[1] + noise3[1], seen[2] + noise3[2]])
    return finish(pb.STATUS_OK, "", first)


def percentile(values, p):
    """The p-th percentile (0..100) by the nearest rank."""
    if not values:
        return 0.0
    s = sorted(values)
    rank = max(1, int(math.ceil(p / 100.0 * len(s))))
    return s[min(rank, len(s)) - 1]
