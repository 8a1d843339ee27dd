"""The client's reward option names are the server's: checked against the committed contract.

``openapi.yaml`` is what the app serves (tests/contract checks that drift), so comparing with it
keeps the client free of server imports while catching an option added or renamed on one side.
"""

from __future__ import annotations

import yaml

from reward_client._base import OPTION_NAMES
from tests.paths import REPO

OPENAPI = REPO / "openapi.yaml"


def test_client_option_names_equal_the_served_reward_options_schema():
    schemas = yaml.safe_load(OPENAPI.read_text())["components"]["schemas"]
    assert set(OPTION_NAMES) == set(schemas["RewardOptionsModel"]["properties"])
