image_width: 640
ÿþ
