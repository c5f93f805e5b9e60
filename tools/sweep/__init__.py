"""Sweeps: one job description (docking grid or bag re-scoring), local or Ray executors."""
