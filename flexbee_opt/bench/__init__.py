"""Benchmarks that measure methods side by side in one process and write JSON, markdown and figures.

Each benchmark is a module with ``main(...)``; ``flexbee bench <target>`` runs them (flexbee_opt.cli.bench).
"""
