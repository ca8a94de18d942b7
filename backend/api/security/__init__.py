"""API security: tokens and scopes, security headers, CORS, request size and rate limits.

``install.install_security`` puts the layers on an app. Design, settings and the figures from
the tests: docs/security.md.
"""
