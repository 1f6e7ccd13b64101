"""A Python client of cathplan's gRPC service cathplan.v1.CatheterPlanner.

Needs the stubs that the CMake build generates beside a copy of this package in
build/clients/python: run with PYTHONPATH=build/clients/python and Debian's
/usr/bin/python3 (python3-grpcio, python3-protobuf).
"""

from .client import (DEFAULT_MAX_MESSAGE_BYTES, TOKEN_ENVIRONMENT, Client, PlanCancelled,  # noqa: F401
                     read_token_file)
from .trajectory import read_via_csv, trajectory  # noqa: F401
