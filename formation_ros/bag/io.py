"""Split into :mod:`.open`, :mod:`.salvage` and :mod:`.decode` (this re-export goes with the
redesign's last commit)."""

from .decode import PoseSample, Timed, pose_sample, read_topic  # noqa: F401
from .open import Bag, BagMessage, open_bag  # noqa: F401
from .salvage import MCAP_MAGIC, SalvagedMcap, has_mcap_footer, salvage_mcap, typestore_from_schemas  # noqa: F401
