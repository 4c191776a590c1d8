name: forgot_the_blocks
