-- Who added each API token (an account's name, or `cli:USER`), and when it stops working (NULL:
-- never). A token whose owner's account was removed is listed as orphaned.
ALTER TABLE api_tokens ADD COLUMN owner TEXT;
ALTER TABLE api_tokens ADD COLUMN expires_at_ms INTEGER;
