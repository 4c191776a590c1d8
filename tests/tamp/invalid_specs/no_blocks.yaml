name: nothing_to_build
blocks: []
