"""Test isolation: every pytest process gets its own DDS domain, localhost discovery only."""

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from cell_contract.dds import cell_environment, private_domain_id  # noqa: E402

os.environ.update(cell_environment(domain_id=private_domain_id()))
