# VGG16's 13 convs with 6 input channels.
name: vgg16
checkpoint: null
