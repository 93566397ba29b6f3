"""Study protocols: pydantic models, loading from TOML, trial planning, counterbalancing.

>>> from station.protocol import load_protocol, plan_block_trials, next_block_order
>>> loaded = load_protocol("hrc_obstacle")
>>> order = next_block_order(loaded.protocol, completed_orders=[])
>>> order
('individual', 'robot_follower', 'robot_equal', 'robot_leader')
>>> len(plan_block_trials(loaded.protocol, block_index=0, session_seed=7))
45
"""

from station.protocol._issues import Issue, ProtocolValidationError
from station.protocol.load import LoadedProtocol, builtin_dir, list_builtin, load_protocol, parse_protocol
from station.protocol.models import (
    BLOCK_KINDS,
    DEFAULT_LEADER_COEFFICIENTS,
    ROBOT_KINDS,
    Block,
    BlockKind,
    BlockKindName,
    Break,
    Consent,
    Counterbalancing,
    Fit,
    Loop,
    Partner,
    Plant,
    Protocol,
    Task,
    Timing,
    TlxSettings,
)
from station.protocol.plan import (
    Condition,
    ScheduledBlock,
    TrialSpec,
    block_rng,
    block_specs_in_order,
    canonical_orders,
    conditions,
    index_of_difficulty,
    next_block_order,
    plan_block_trials,
    protocol_order,
)

__all__ = [
    "BLOCK_KINDS",
    "DEFAULT_LEADER_COEFFICIENTS",
    "ROBOT_KINDS",
    "Block",
    "BlockKind",
    "BlockKindName",
    "Break",
    "Condition",
    "Consent",
    "Counterbalancing",
    "Fit",
    "Issue",
    "LoadedProtocol",
    "Loop",
    "Partner",
    "Plant",
    "Protocol",
    "ProtocolValidationError",
    "ScheduledBlock",
    "Task",
    "Timing",
    "TlxSettings",
    "TrialSpec",
    "block_rng",
    "block_specs_in_order",
    "builtin_dir",
    "canonical_orders",
    "conditions",
    "index_of_difficulty",
    "list_builtin",
    "load_protocol",
    "next_block_order",
    "parse_protocol",
    "plan_block_trials",
    "protocol_order",
]
