"""The `berth` command line: one module per verb, registered in `tools.cli.main.VERBS`."""
