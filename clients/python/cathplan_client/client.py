"""A small client of cathplan.v1.CatheterPlanner: one method an RPC.

    from cathplan_client import Client
    with Client("127.0.0.1:50051") as c:
        eq = c.equilibrium("paper-catheter", currents=[0.3, 0, 0, 0.3, 0, 0])
        print(eq.status, list(eq.theta))

Beyond loopback (interfaces.md § Security): TLS with the server's CA (tls_ca), a client
certificate for mutual TLS (tls_cert, tls_key), and a token sent as
`authorization: Bearer TOKEN` on every call:

    with Client("planner.lab:50051", tls_ca="ca.pem", tls_cert="me.pem", tls_key="me.key",
                token=read_token_file("planner.token")) as c:
        ...

A model is a cathplan_pb2.Model (sent inline) or a str (the id of a model the server holds:
PutModel's answer, or a bundled name such as "paper-catheter"). An RPC error raises
grpc.RpcError (code() and details() say what); a numerical outcome is the answer's own
status field.
"""

import os

import grpc

from cathplan.v1 import cathplan_pb2 as pb
from cathplan.v1 import cathplan_pb2_grpc as pb_grpc
from grpc_std import health_pb2, health_pb2_grpc

# The server's default message limit (ServerOptions::max_message_bytes).
DEFAULT_MAX_MESSAGE_BYTES = 16 << 20


# The environment variable that holds a token when no token file is given.
TOKEN_ENVIRONMENT = "CATHPLAN_TOKEN"


def read_token_file(path):
    """A client's token file: the token alone on one line (blank lines and # comments
    skipped). Raises ValueError naming the file and line when it holds anything else."""
    token, found_at = None, 0
    with open(path) as f:
        for line_no, line in enumerate(f, 1):
            value = line.split("#", 1)[0].strip(" \t\r\n")
            if not value:
                continue
            where = "%s line %d" % (path, line_no)
            if " " in value or "\t" in value:
                raise ValueError(where + ": a client's token file holds the token alone "
                                 "(not the server's NAME ROLE TOKEN)")
            if found_at:
                raise ValueError("%s: a second token (the first is on line %d)" % (where, found_at))
            token, found_at = value, line_no
    if token is None:
        raise ValueError("%s: no token in the file" % path)
    return token


def _read(path):
    with open(path, "rb") as f:
        return f.read()


class PlanCancelled(Exception):
    """The progress callback of Client.plan returned False."""


def _set_model(request, model):
    if isinstance(model, str):
        request.model_id = model
    elif isinstance(model, pb.Model):
        request.model.CopyFrom(model)
    else:
        raise TypeError("model must be a cathplan_pb2.Model or a model id (str)")


class Client:
    def __init__(self, target, timeout=None, max_message_bytes=DEFAULT_MAX_MESSAGE_BYTES, tls_ca=None,
                 tls_cert=None, tls_key=None, tls=False, tls_server_name=None, token=None):
        """target: "host:port". timeout: the default deadline of every call (s); None: none.
        TLS when any of tls_ca (PEM file of the server's CA), tls_cert and tls_key (PEM files:
        this client's certificate and key, mutual TLS) is given, or tls is True (the
        system's CAs). tls_server_name: the name the server's certificate must carry when
        not the target's host. token: sent as `authorization: Bearer TOKEN` on every call
        (None: $CATHPLAN_TOKEN, when set)."""
        options = [("grpc.max_receive_message_length", max_message_bytes),
                   ("grpc.max_send_message_length", max_message_bytes)]
        if bool(tls_cert) != bool(tls_key):
            raise ValueError("tls_cert and tls_key go together (mutual TLS)")
        if tls or tls_ca or tls_cert:
            credentials = grpc.ssl_channel_credentials(
                root_certificates=_read(tls_ca) if tls_ca else None,
                private_key=_read(tls_key) if tls_key else None,
                certificate_chain=_read(tls_cert) if tls_cert else None)
            if tls_server_name:
                options.append(("grpc.ssl_target_name_override", tls_server_name))
            self.channel = grpc.secure_channel(target, credentials, options=options)
        else:
            self.channel = grpc.insecure_channel(target, options=options)
        if token is None:
            token = os.environ.get(TOKEN_ENVIRONMENT) or None
        # As metadata rather than call credentials: gRPC sends those over TLS only, and a
        # token works on plaintext loopback too.
        self.metadata = (("authorization", "Bearer " + token),) if token else ()
        self.stub = pb_grpc.CatheterPlannerStub(self.channel)
        self.timeout = timeout

    def close(self):
        self.channel.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def wait_ready(self, timeout):
        """Blocks until connected; raises grpc.FutureTimeoutError after `timeout` s."""
        grpc.channel_ready_future(self.channel).result(timeout=timeout)

    def _timeout(self, timeout):
        return self.timeout if timeout is None else timeout

    def equilibrium(self, model, currents=(), start_theta=(), solver=pb.SOLVER_UNSPECIFIED, timeout=None,
                    previous=None):
        """The Equilibrium for currents u (A); empty currents read as zeros. previous: an
        earlier Equilibrium whose contact state this one continues (friction acts)."""
        request = pb.EquilibriumRequest(currents=list(currents), start_theta=list(start_theta), solver=solver)
        if previous is not None:
            request.previous.CopyFrom(previous)
        _set_model(request, model)
        return self.stub.Equilibrium(request, timeout=self._timeout(timeout), metadata=self.metadata)

    def jacobian(self, model, currents=(), start_theta=(), solver=pb.SOLVER_UNSPECIFIED, timeout=None):
        request = pb.JacobianRequest(currents=list(currents), start_theta=list(start_theta), solver=solver)
        _set_model(request, model)
        return self.stub.Jacobian(request, timeout=self._timeout(timeout), metadata=self.metadata)

    def plan(self, request, on_progress=None, timeout=None):
        """The streaming Plan: on_progress(PlanProgress) for every update (return False to
        cancel: raises PlanCancelled), then returns the final Plan."""
        call = self.stub.Plan(request, timeout=self._timeout(timeout), metadata=self.metadata)
        result = None
        for update in call:
            which = update.WhichOneof("update")
            if which == "progress":
                if on_progress is not None and on_progress(update.progress) is False:
                    call.cancel()
                    raise PlanCancelled("the plan was cancelled by its progress callback")
            elif which == "result":
                result = update.result
        if result is None:
            raise RuntimeError("the Plan stream ended without a result")
        return result

    def put_model(self, model, timeout=None):
        """Stores a Model on the server; returns its model_id."""
        return self.stub.PutModel(pb.PutModelRequest(model=model), timeout=self._timeout(timeout),
                                  metadata=self.metadata).model_id

    def get_model(self, model_id, timeout=None):
        return self.stub.GetModel(pb.GetModelRequest(model_id=model_id), timeout=self._timeout(timeout),
                                  metadata=self.metadata)

    def equilibrium_batch(self, model, currents_list, solver=pb.SOLVER_UNSPECIFIED, warm_start=False, timeout=None):
        """One Equilibrium per current vector, in order; warm_start: each from the previous."""
        request = pb.EquilibriumBatchRequest(
            currents=[pb.CurrentVector(values=list(u)) for u in currents_list],
            solver=solver, warm_start=warm_start)
        _set_model(request, model)
        return list(self.stub.EquilibriumBatch(request, timeout=self._timeout(timeout), metadata=self.metadata).results)

    def calibrate(self, model, observations, fit=(), noise=0.0, loss="", timeout=None):
        """Calibrate (calibration.md): observations are (currents, tip) or (currents, tip, sigma)
        tuples, in order; returns the CalibrateResponse (fitted model and report)."""
        obs = []
        for o in observations:
            sigma = o[2] if len(o) > 2 else 0.0
            obs.append(pb.Observation(currents=list(o[0]), tip=list(o[1]), sigma=sigma))
        request = pb.CalibrateRequest(observations=obs, fit=list(fit), noise=noise, loss=loss)
        _set_model(request, model)
        return self.stub.Calibrate(request, timeout=self._timeout(timeout), metadata=self.metadata)
    def design_experiment(self, model, count, fit=(), max_current=0.0, seed=0, noise=0.0, candidates=0,
                          timeout=None):
        """DesignExperiment (calibration.md): `count` D-optimal current vectors for the groups
        `fit` within |u| <= max_current (0: from the model); returns the
        DesignExperimentResponse (currents, in_contact, expected standard errors)."""
        request = pb.DesignExperimentRequest(fit=list(fit), count=count, max_current=max_current, seed=seed,
                                             noise=noise, candidates=candidates)
        _set_model(request, model)
        return self.stub.DesignExperiment(request, timeout=self._timeout(timeout), metadata=self.metadata)

    def replay(self, model, plan, solver=pb.SOLVER_UNSPECIFIED, timeout=None):
        """A Plan's currents executed in order on a model: the same Plan with the tips that
        result (rms_error / max_error: their distances from the plan's tips)."""
        request = pb.ReplayRequest(plan=plan, solver=solver)
        _set_model(request, model)
        return self.stub.Replay(request, timeout=self._timeout(timeout), metadata=self.metadata)

    def stabilize(self, model, currents=(), previous=None, max_current=0.0, flow_direction=(), flow_diameter=0.0,
                  max_flow_speed=0.0, max_iterations=0, solver=pb.SOLVER_UNSPECIFIED, timeout=None):
        """Stabilize (README § Contact stability): the currents that hold the tip where it is
        with the smallest contact ratio |f_t|/f_n; `previous` an Equilibrium whose contact
        state continues; with flow_direction also the survivable flow. Returns the
        StabilizeResponse."""
        request = pb.StabilizeRequest(currents=list(currents), max_current=max_current,
                                      flow_direction=list(flow_direction), flow_diameter=flow_diameter,
                                      max_flow_speed=max_flow_speed, max_iterations=max_iterations, solver=solver)
        if previous is not None:
            request.previous.CopyFrom(previous)
        _set_model(request, model)
        return self.stub.Stabilize(request, timeout=self._timeout(timeout), metadata=self.metadata)

    def health(self, service="", timeout=None):
        """grpc.health.v1 status name of `service` ("" for the whole server): "SERVING", ..."""
        stub = health_pb2_grpc.HealthStub(self.channel)
        response = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=self._timeout(timeout),
                              metadata=self.metadata)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)
