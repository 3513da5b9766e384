# Dynamic Weight Average (Liu et al. 2019).
name: dwa
temperature: 2.0
