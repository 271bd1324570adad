"""Pictures of motion: skeleton drawing, clips, videos and live overlays.

May import: data, net (to draw predictions as they arrive) and OpenCV. Nothing below
imports this package.
"""
