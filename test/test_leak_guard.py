"""The suite's leak guard (test/conftest.py): a process a test leaves is found by its tag."""
import os
import subprocess
import sys

import conftest


def test_a_started_process_carries_the_owner_tag_and_is_found():
    proc = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'],
                            start_new_session=True)
    try:
        assert proc.pid in conftest.owned_processes()
        left = conftest._reap_leftovers(before=set(), grace_s=0.0)
        assert proc.pid in left
        assert proc.wait(timeout=10) == -9      # killed by its id
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_an_untagged_process_is_not_ours():
    env = {k: v for k, v in os.environ.items() if k != 'MONET_TEST_OWNER'}
    proc = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], env=env)
    try:
        assert proc.pid not in conftest.owned_processes()
    finally:
        proc.kill()
        proc.wait()


def test_a_process_that_ends_within_the_grace_is_not_a_leak():
    proc = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(0.5)'])
    try:
        assert conftest._reap_leftovers(before=set(), grace_s=10.0) == {}
    finally:
        proc.wait()
