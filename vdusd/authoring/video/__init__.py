"""Video input pipelines (book ch. 4.3): camera tracking (track_camera), frame and mask reading
(video_io), synthetic ground-truth videos (synthetic)."""
