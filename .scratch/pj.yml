%YAML 1.2
---
# calharp chessboard /work/shared/data/harp_pjlab_sensorscalibration/chessboards --pattern 15x17 -o .scratch/pj.yml
# cv2.calibrateCamera on 8 photo(s) of a 15x17 board: reprojection RMS 0.3051 px
image_width: 1920
image_height: 1200
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1057.8332753463615, 0., 964.27755839674978, 0.,
       1059.728789182308, 582.21172652288715, 0., 0., 1. ]
distortion_model: plumb_bob
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -0.14924497706679582, 0.096824770713152819,
       -0.00020651985315236219, -0.00048596775405400334,
       -0.023390784075200927 ]
