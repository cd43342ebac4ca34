"""Helpers of the multi-process graph tests (not a test module)."""
from __future__ import annotations

import os

import pytest


def set_ros_domain(monkeypatch, base: int) -> None:
    """A DDS domain of its own for this test process, discovery on localhost only."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(base + os.getpid() % 50))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def log_tails(log_dir, codes) -> str:
    """The last 30 log lines of every node that exited non-zero."""
    out = []
    for name, code in codes.items():
        if code != 0:
            f = log_dir / f'{name}.log'
            tail = f.read_text().splitlines()[-30:] if f.exists() else ['(no log)']
            out.append(f'--- {name} exit {code}:\n' + '\n'.join(tail))
    return '\n'.join(out)


def domain_fixture(base: int):
    """A pytest fixture: own DDS domain (``base`` + pid mod 50), rclpy initialised around the test."""
    @pytest.fixture
    def domain(monkeypatch):
        import rclpy
        set_ros_domain(monkeypatch, base)
        rclpy.init()
        yield
        rclpy.try_shutdown()
    return domain
