"""On-board unit (OBU) for jam-front detection and anticipation by inter-vehicle communication.

Pure core: `model`, `config`, `detector`, `store`, `predictor`, `packet`, `core`.
Shell: `canio` (CAN bus), `radio` (zenoh), `node` (process loop), `__main__` (CLI).
"""

__version__ = "0.1.0"
