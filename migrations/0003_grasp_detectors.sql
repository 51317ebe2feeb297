-- Which detectors judged each grasp: the set's name and its model files with their SHA-256
-- (a JSON array of {"file", "sha256"}). NULL for grasps recorded before this was kept.
ALTER TABLE grasps ADD COLUMN detectors TEXT;
ALTER TABLE grasps ADD COLUMN models_json TEXT;
