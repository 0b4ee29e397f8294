"""Executors start a job's training child; `local` runs it as a subprocess on this machine."""
