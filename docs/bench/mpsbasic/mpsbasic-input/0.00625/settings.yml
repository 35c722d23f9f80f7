dim: 2
particleDistance: 0.00625
dt: 0.00025
endTime: 0.010875000000000001
outputPeriod: 0.10875000000000001
cflCondition: 0.5
numPhysicalCores: 1
domainMin: [-0.03125, -0.03125, 0.0]
domainMax: [1.0375, 1.2312500000000002, 0.0]
defaultDensity: 1000.0
kinematicViscosity: 1e-06
xyz-input: true
gravity: [0.0, -9.8, 0.0]
surfaceDetection-numberDensity-threshold: 0.97
surfaceDetection-particleDistribution: false
surfaceDetection-particleDistribution-threshold: 1.0
pressureCalculationMethod: Implicit
compressibility: 4.5e-10
relaxationCoefficientForPressure: 0.2
soundSpeed: 17.1
collisionDistanceRatio: 0.5
coefficientOfRestitution: 0.2
radiusRatioForNumberDensity: 2.1
radiusRatioForGradient: 2.1
radiusRatioForLaplacian: 2.1
particlesPath: ./input.prof
outputVtkInBinary: true
