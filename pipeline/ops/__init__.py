"""Operations after launch: the ledger, trust criteria, approvals and the operator console."""
