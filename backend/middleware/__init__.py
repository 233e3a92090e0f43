"""Pure ASGI middleware: request metrics and the audit log."""
