"""Workflows: library functions that chain stages through their files and return typed results.

Each is what one CLI command does, callable from Python; the CLI only parses flags, calls one of these and renders
the result (tables, JSON). Nothing here prints or imports `pointglip_data.cli`; progress reaches the caller through
callbacks.

    from pointglip_data.workflows.demo import DemoConfig, DemoResult, run_demo
    from pointglip_data.workflows.detect import DetectSummary, detect_to_file
"""
