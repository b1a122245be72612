"""Silence gymnasium-robotics' import-time notice about its Adroit envs, which ExICL does not use.

gymnasium-robotics prints that notice to stderr (it is not a warning, so ``warnings``
filters cannot catch it) from ``farama_notifications`` when it is imported; dropping the
Adroit messages from that table before the import keeps every other notice.
"""

from __future__ import annotations


def drop_adroit_notice() -> None:
    """Remove the Adroit reward-change messages from ``farama_notifications`` (idempotent)."""
    try:
        from farama_notifications import notifications
    except ImportError:  # not installed: nothing would be printed
        return
    robotics = notifications.get("gymnasium_robotics", {})
    for version in [v for v, message in robotics.items() if "Adroit" in message]:
        del robotics[version]
