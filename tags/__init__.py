"""tags: cameras and fiducials — lens models, calibration, AprilTag detection, tag poses.

The package map (import from the modules; nothing heavy runs at import):

    tags.types        records and array aliases shared by every package
    tags.frames       frames and conventions, tag corner order (TL, TR, BR, BL)
    tags.camera       CameraModel: pinhole radtan / fisheye project, unproject, gtsam
    tags.camera_yaml  ROS camera_info and Kalibr YAML
    tags.calibrate    checkerboard calibration that drops the views that break it
    tags.family       official tag bitmaps; OpenCV corners -> official corners
    tags.decode       bit reader and decoder (hamming, decision margin)
    tags.detect       TagDetector: detection, ROI tracking, rectified views
    tags.detector_config  DetectorConfig and its choices
    tags.track        ROI tracking helpers: predicted tags, tracks, search boxes
    tags.refine       sub-pixel corners from edge-line fits in undistorted pixels
    tags.rectify      perspective views of a wide-angle image
    tags.pose         both IPPE solutions per tag, multi-tag PnP
    tags.layout       tag layouts (world.yaml `tags:`)
    tags.synthetic    render official tags / checkerboards through a lens, with truth
    tags.errors       BerthError and the tags exceptions
"""

__all__ = [
    "calibrate",
    "camera",
    "camera_yaml",
    "decode",
    "detect",
    "detector_config",
    "errors",
    "family",
    "frames",
    "layout",
    "pose",
    "rectify",
    "refine",
    "synthetic",
    "track",
    "types",
]
