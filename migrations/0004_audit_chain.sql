-- Each audit line is chained to the one before it: hash = SHA-256 of the previous line's hash
-- and this line's fields (auth::accounts::audit_hash). Changing or removing a line breaks every
-- hash after it; `sixthfinger audit verify` names the first broken line. Lines written before
-- the chain existed keep a NULL hash.
ALTER TABLE audit ADD COLUMN hash TEXT;
