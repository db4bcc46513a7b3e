"""Landmark ground truth: the SQLite store, the edit session and its viewport, matcher
suggestions and predicted partners, projects on disk (imports, exports) and their
evaluation."""
