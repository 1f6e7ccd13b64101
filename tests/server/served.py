"""The server program under test, for the Python end-to-end tests (python_e2e.py,
python_track_e2e.py): the command line they share, a server started on an ephemeral
loopback port, and a test case class that holds one for all its tests.

ctest runs each test file as a script with /usr/bin/python3, so that this file's folder is
first on sys.path and `import served` finds it.
"""

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest

ARGS = None  # --server, --cli: set by main()
SOURCE = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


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


class ServedTestCase(unittest.TestCase):
    """One server for the whole class: serve() in setUpClass starts it in a fresh temporary
    folder (make_tmp(): cls.tmp; then cls.proc, cls.target, cls.log); tearDownClass closes
    what own() was given (clients), stops the server with SIGTERM and removes the folder."""

    @classmethod
    def make_tmp(cls, prefix):
        cls.tmp = tempfile.mkdtemp(prefix=prefix)
        cls.owned = []
        return cls.tmp

    @classmethod
    def serve(cls, *flags):
        cls.proc, cls.target, cls.log = start_server(cls.tmp, *flags)

    @classmethod
    def own(cls, closable):
        """`closable`, closed at the class's end."""
        cls.owned.append(closable)
        return closable

    @classmethod
    def tearDownClass(cls):
        for closable in cls.owned:
            closable.close()
        cls.proc.send_signal(signal.SIGTERM)
        cls.proc.wait(timeout=30)
        cls.log.close()
        shutil.rmtree(cls.tmp, ignore_errors=True)


def main():
    """Parses --server and --cli, then runs the calling script's tests."""
    global ARGS
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True, help="cathplan_test_server")
    parser.add_argument("--cli", required=True, help="cathplan")
    ARGS, rest = parser.parse_known_args()
    unittest.main(module="__main__", argv=[sys.argv[0]] + rest, verbosity=2)
