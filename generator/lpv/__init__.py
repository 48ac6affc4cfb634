"""Stages 2-4: incremental form (Gateaux derivative), LPV embedding, generalized plant."""
