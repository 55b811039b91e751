"""The ledger: runs, vendors, horizons, scores, events and payments in one append-only,
hash-chained SQLite file (sqlite-utils), and the vendor ratings computed from it."""

from cloudapc.ledger import views
from cloudapc.ledger.chain import Verification
from cloudapc.ledger.payments import Payment, horizon_payments
from cloudapc.ledger.ratings import NEUTRAL, History, RatingBook
from cloudapc.ledger.store import (
    CalibratedGains,
    Ledger,
    LedgerError,
    RunRecorder,
    VendorEntry,
    code_version,
    default_path,
)

__all__ = [
    "NEUTRAL", "CalibratedGains", "History", "Ledger", "LedgerError", "Payment", "RatingBook",
    "RunRecorder", "VendorEntry", "Verification", "code_version", "default_path",
    "horizon_payments", "views",
]
