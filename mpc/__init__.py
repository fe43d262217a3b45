"""Trackers fed by the disturbance estimate: DFBC and MPC. Imports only ``metacal.symbolic``."""
