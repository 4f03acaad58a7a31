-- version 3: the whole-file sha256 a client announced with X-Content-SHA256 while uploading a file
-- whose manifest entry has none. Kept apart from expected_sha256 (the manifest's), so a wrong
-- announcement can be forgotten without touching what the manifest says.
ALTER TABLE files ADD COLUMN header_sha256 TEXT;
