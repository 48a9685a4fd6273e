"""Reports: terminal text, JSON (see AuditResult.to_json), and later HTML and plots.

A report never recomputes: it formats a result object.
"""
