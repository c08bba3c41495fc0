"""Flight animations: the eye's view, the goal image and the error image on the eye map, and a chase
camera, written as MP4 (GIF fallback) and into TensorBoard.

``FlightRecorder`` (record.py) is the ``observe`` hook that keeps one body's poses and images at the
frame times; ``FlightAnimator`` (flight.py) turns such records into videos; ``ChaseCamera`` (chase.py)
renders the world from behind and above a body with the project's pinhole eye and renderer (the
Gymnasium environment's ``render()`` too); ``EyeMapRaster`` (eyemap.py) draws eye-map pictures fast;
``video.py`` writes MP4, GIF and TensorBoard GIFs.
"""

from .chase import ChaseCamera, look_at
from .eyemap import EyeMapRaster, colorize
from .flight import FlightAnimator
from .record import FlightRecord, FlightRecorder, frame_schedule
from .video import GifFrames, add_gif_summary, mp4_available, open_video

__all__ = [
    "ChaseCamera",
    "EyeMapRaster",
    "FlightAnimator",
    "FlightRecord",
    "FlightRecorder",
    "GifFrames",
    "add_gif_summary",
    "colorize",
    "frame_schedule",
    "look_at",
    "mp4_available",
    "open_video",
]
