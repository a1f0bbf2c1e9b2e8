"""Authoring from video (book §4.3): camera tracking and Kalman active-contour tracking of the
character with a 2D skeleton tied to its contours."""
