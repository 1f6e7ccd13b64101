"""A small client of cathplan.v1.CatheterPlanner: one method an RPC.

    from cathplan_client import Client
    with Client("127.0.0.1:50051") as c:
        eq = c.equilibrium("paper-catheter", currents=[0.3, 0, 0, 0.3, 0, 0])
        print(eq.status, list(eq.theta))

A model is a cathplan_pb2.Model (sent inline) or a str (the id of a model the server holds:
PutModel's answer, or a bundled name such as "paper-catheter"). An RPC error raises
grpc.RpcError (code() and details() say what); a numerical outcome is the answer's own
status field.
"""

import grpc

from cathplan.v1 import cathplan_pb2 as pb
from cathplan.v1 import cathplan_pb2_grpc as pb_grpc
from grpc_std import health_pb2, health_pb2_grpc

# The server's default message limit (ServerOptions::max_message_bytes).
DEFAULT_MAX_MESSAGE_BYTES = 16 << 20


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
    def __init__(self, target, timeout=None, max_message_bytes=DEFAULT_MAX_MESSAGE_BYTES):
        """target: "host:port". timeout: the default deadline of every call (s); None: none."""
        self.channel = grpc.insecure_channel(
            target,
            options=[("grpc.max_receive_message_length", max_message_bytes),
                     ("grpc.max_send_message_length", max_message_bytes)])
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

    def equilibrium(self, model, currents=(), start_theta=(), solver=pb.SOLVER_UNSPECIFIED, timeout=None):
        """The Equilibrium for currents u (A); empty currents read as zeros."""
        request = pb.EquilibriumRequest(currents=list(currents), start_theta=list(start_theta), solver=solver)
        _set_model(request, model)
        return self.stub.Equilibrium(request, timeout=self._timeout(timeout))

    def jacobian(self, model, currents=(), start_theta=(), solver=pb.SOLVER_UNSPECIFIED, timeout=None):
        request = pb.JacobianRequest(currents=list(currents), start_theta=list(start_theta), solver=solver)
        _set_model(request, model)
        return self.stub.Jacobian(request, timeout=self._timeout(timeout))

    def plan(self, request, on_progress=None, timeout=None):
        """The streaming Plan: on_progress(PlanProgress) for every update (return False to
        cancel: raises PlanCancelled), then returns the final Plan."""
        call = self.stub.Plan(request, timeout=self._timeout(timeout))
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
        return self.stub.PutModel(pb.PutModelRequest(model=model), timeout=self._timeout(timeout)).model_id

    def get_model(self, model_id, timeout=None):
        return self.stub.GetModel(pb.GetModelRequest(model_id=model_id), timeout=self._timeout(timeout))

    def equilibrium_batch(self, model, currents_list, solver=pb.SOLVER_UNSPECIFIED, warm_start=False, timeout=None):
        """One Equilibrium per current vector, in order; warm_start: each from the previous."""
        request = pb.EquilibriumBatchRequest(
            currents=[pb.CurrentVector(values=list(u)) for u in currents_list],
            solver=solver, warm_start=warm_start)
        _set_model(request, model)
        return list(self.stub.EquilibriumBatch(request, timeout=self._timeout(timeout)).results)

    def health(self, service="", timeout=None):
        """grpc.health.v1 status name of `service` ("" for the whole server): "SERVING", ..."""
        stub = health_pb2_grpc.HealthStub(self.channel)
        response = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=self._timeout(timeout))
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)
