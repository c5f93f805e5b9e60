"""Everything a person runs: the `berth` CLI and one subpackage per job."""
