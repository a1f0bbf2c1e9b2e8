"""Authoring from video (book §4.3): camera tracking (track_camera, klt, reconstruction,
bundle), Kalman active-contour tracking of the character with a 2D skeleton tied to its
contours (contours, kalman_contour, skeleton2d, track_contours), frame and mask reading
(video_io: one reader for every video command) and synthetic ground-truth videos (synthetic)."""
