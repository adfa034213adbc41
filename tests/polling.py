"""Bounded polling for tests that drive a live app: wait until a condition holds, or fail saying what."""
import time


def wait_for(pred, timeout: float = 30.0, what: str = "condition"):
    """Poll ``pred`` until it returns something truthy (returned), or raise after ``timeout`` seconds."""
    end = time.time() + timeout
    while time.time() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"{what} not met within {timeout} s")


def wait_ready(client, timeout: float = 60.0, headers=None) -> dict:
    """Wait for the explorer's readiness endpoint (the model worker has loaded its model); its JSON."""
    def ready():
        r = client.get("/api/ready", headers=headers)
        return r.json() if r.status_code == 200 else None
    return wait_for(ready, timeout, "server ready")
