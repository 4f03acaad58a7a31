-- version 2: a free-text label per token (who or what it was issued to) and the time it was last
-- used, so an operator can tell tokens apart without ever seeing them.
ALTER TABLE tokens ADD COLUMN label TEXT NOT NULL DEFAULT '';
ALTER TABLE tokens ADD COLUMN last_used_ms INTEGER;
