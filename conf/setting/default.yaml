# The default DMControl rendering (skybox and floor as the suite draws them).
name: default
background: null
