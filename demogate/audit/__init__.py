"""Audit of LeRobot v3 datasets written elsewhere: ``python -m demogate.audit PATH`` / ``demogate-audit``."""

from demogate.audit.findings import Finding, Severity, Skipped
from demogate.audit.runner import AuditReport, audit

__all__ = ["AuditReport", "Finding", "Severity", "Skipped", "audit"]
